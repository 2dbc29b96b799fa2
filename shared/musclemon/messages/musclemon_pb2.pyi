from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class GenerationMode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    GENERATION_MODE_UNSPECIFIED: _ClassVar[GenerationMode]
    GENERATION_MODE_LIVE: _ClassVar[GenerationMode]
    GENERATION_MODE_REPLAY: _ClassVar[GenerationMode]
    GENERATION_MODE_DEMO: _ClassVar[GenerationMode]
    GENERATION_MODE_TEST: _ClassVar[GenerationMode]

class RawFlag(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    RAW_FLAG_NONE: _ClassVar[RawFlag]
    RAW_FLAG_GAP_BEFORE: _ClassVar[RawFlag]
    RAW_FLAG_DEVICE_RESET: _ClassVar[RawFlag]
    RAW_FLAG_CLOCK_STEP: _ClassVar[RawFlag]
    RAW_FLAG_UNCALIBRATED: _ClassVar[RawFlag]
    RAW_FLAG_SATURATED: _ClassVar[RawFlag]

class EstimateFlag(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ESTIMATE_FLAG_NONE: _ClassVar[EstimateFlag]
    ESTIMATE_FLAG_SLACK: _ClassVar[EstimateFlag]
    ESTIMATE_FLAG_FORCE_OUT_OF_RANGE: _ClassVar[EstimateFlag]
    ESTIMATE_FLAG_GAP_BEFORE: _ClassVar[EstimateFlag]
    ESTIMATE_FLAG_TIME_INVALID: _ClassVar[EstimateFlag]
    ESTIMATE_FLAG_WARMUP: _ClassVar[EstimateFlag]
    ESTIMATE_FLAG_INVALID_INPUT: _ClassVar[EstimateFlag]
    ESTIMATE_FLAG_SOLVER_FAILED: _ClassVar[EstimateFlag]
    ESTIMATE_FLAG_ACTIVATION_CLIPPED: _ClassVar[EstimateFlag]
    ESTIMATE_FLAG_ANGLE_OUT_OF_RANGE: _ClassVar[EstimateFlag]
    ESTIMATE_FLAG_LOAD_EXCEEDS_CAPACITY: _ClassVar[EstimateFlag]
    ESTIMATE_FLAG_FIBER_LENGTH_INVALID: _ClassVar[EstimateFlag]
    ESTIMATE_FLAG_PASSIVE_EXCEEDS_BOUND: _ClassVar[EstimateFlag]

class SolverStatus(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    SOLVER_STATUS_UNSPECIFIED: _ClassVar[SolverStatus]
    SOLVER_STATUS_SOLVED: _ClassVar[SolverStatus]
    SOLVER_STATUS_LEAST_VIOLATION: _ClassVar[SolverStatus]
    SOLVER_STATUS_FAILED: _ClassVar[SolverStatus]
    SOLVER_STATUS_SKIPPED: _ClassVar[SolverStatus]

class CueKind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    CUE_KIND_UNSPECIFIED: _ClassVar[CueKind]
    CUE_KIND_VELOCITY_LOSS: _ClassVar[CueKind]
    CUE_KIND_SHORT_RANGE: _ClassVar[CueKind]
    CUE_KIND_SET_COMPLETE: _ClassVar[CueKind]

class VelocityLossMeasure(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    VELOCITY_LOSS_MEASURE_UNSPECIFIED: _ClassVar[VelocityLossMeasure]
    VELOCITY_LOSS_MEASURE_BODY: _ClassVar[VelocityLossMeasure]
    VELOCITY_LOSS_MEASURE_MUSCLE: _ClassVar[VelocityLossMeasure]

class Level(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    LEVEL_UNSPECIFIED: _ClassVar[Level]
    LEVEL_DEBUG: _ClassVar[Level]
    LEVEL_INFO: _ClassVar[Level]
    LEVEL_WARNING: _ClassVar[Level]
    LEVEL_ERROR: _ClassVar[Level]

class AlarmPriority(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ALARM_PRIORITY_UNSPECIFIED: _ClassVar[AlarmPriority]
    ALARM_PRIORITY_LOW: _ClassVar[AlarmPriority]
    ALARM_PRIORITY_MEDIUM: _ClassVar[AlarmPriority]
    ALARM_PRIORITY_HIGH: _ClassVar[AlarmPriority]

class AlarmKind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ALARM_KIND_UNSPECIFIED: _ClassVar[AlarmKind]
    ALARM_KIND_TECHNICAL: _ClassVar[AlarmKind]
    ALARM_KIND_LIMIT: _ClassVar[AlarmKind]
GENERATION_MODE_UNSPECIFIED: GenerationMode
GENERATION_MODE_LIVE: GenerationMode
GENERATION_MODE_REPLAY: GenerationMode
GENERATION_MODE_DEMO: GenerationMode
GENERATION_MODE_TEST: GenerationMode
RAW_FLAG_NONE: RawFlag
RAW_FLAG_GAP_BEFORE: RawFlag
RAW_FLAG_DEVICE_RESET: RawFlag
RAW_FLAG_CLOCK_STEP: RawFlag
RAW_FLAG_UNCALIBRATED: RawFlag
RAW_FLAG_SATURATED: RawFlag
ESTIMATE_FLAG_NONE: EstimateFlag
ESTIMATE_FLAG_SLACK: EstimateFlag
ESTIMATE_FLAG_FORCE_OUT_OF_RANGE: EstimateFlag
ESTIMATE_FLAG_GAP_BEFORE: EstimateFlag
ESTIMATE_FLAG_TIME_INVALID: EstimateFlag
ESTIMATE_FLAG_WARMUP: EstimateFlag
ESTIMATE_FLAG_INVALID_INPUT: EstimateFlag
ESTIMATE_FLAG_SOLVER_FAILED: EstimateFlag
ESTIMATE_FLAG_ACTIVATION_CLIPPED: EstimateFlag
ESTIMATE_FLAG_ANGLE_OUT_OF_RANGE: EstimateFlag
ESTIMATE_FLAG_LOAD_EXCEEDS_CAPACITY: EstimateFlag
ESTIMATE_FLAG_FIBER_LENGTH_INVALID: EstimateFlag
ESTIMATE_FLAG_PASSIVE_EXCEEDS_BOUND: EstimateFlag
SOLVER_STATUS_UNSPECIFIED: SolverStatus
SOLVER_STATUS_SOLVED: SolverStatus
SOLVER_STATUS_LEAST_VIOLATION: SolverStatus
SOLVER_STATUS_FAILED: SolverStatus
SOLVER_STATUS_SKIPPED: SolverStatus
CUE_KIND_UNSPECIFIED: CueKind
CUE_KIND_VELOCITY_LOSS: CueKind
CUE_KIND_SHORT_RANGE: CueKind
CUE_KIND_SET_COMPLETE: CueKind
VELOCITY_LOSS_MEASURE_UNSPECIFIED: VelocityLossMeasure
VELOCITY_LOSS_MEASURE_BODY: VelocityLossMeasure
VELOCITY_LOSS_MEASURE_MUSCLE: VelocityLossMeasure
LEVEL_UNSPECIFIED: Level
LEVEL_DEBUG: Level
LEVEL_INFO: Level
LEVEL_WARNING: Level
LEVEL_ERROR: Level
ALARM_PRIORITY_UNSPECIFIED: AlarmPriority
ALARM_PRIORITY_LOW: AlarmPriority
ALARM_PRIORITY_MEDIUM: AlarmPriority
ALARM_PRIORITY_HIGH: AlarmPriority
ALARM_KIND_UNSPECIFIED: AlarmKind
ALARM_KIND_TECHNICAL: AlarmKind
ALARM_KIND_LIMIT: AlarmKind

class Header(_message.Message):
    __slots__ = ("schema_version", "message_type", "ward", "bed", "source", "publish_time_ns", "mode", "batch_seq")
    SCHEMA_VERSION_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_TYPE_FIELD_NUMBER: _ClassVar[int]
    WARD_FIELD_NUMBER: _ClassVar[int]
    BED_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    PUBLISH_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    BATCH_SEQ_FIELD_NUMBER: _ClassVar[int]
    schema_version: int
    message_type: str
    ward: str
    bed: str
    source: str
    publish_time_ns: int
    mode: GenerationMode
    batch_seq: int
    def __init__(self, schema_version: _Optional[int] = ..., message_type: _Optional[str] = ..., ward: _Optional[str] = ..., bed: _Optional[str] = ..., source: _Optional[str] = ..., publish_time_ns: _Optional[int] = ..., mode: _Optional[_Union[GenerationMode, str]] = ..., batch_seq: _Optional[int] = ...) -> None: ...

class Envelope(_message.Message):
    __slots__ = ("header",)
    HEADER_FIELD_NUMBER: _ClassVar[int]
    header: Header
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ...) -> None: ...

class BatchSamples(_message.Message):
    __slots__ = ("header", "device_session", "seq", "t_device_ns", "t_host_ns")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    DEVICE_SESSION_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    T_DEVICE_NS_FIELD_NUMBER: _ClassVar[int]
    T_HOST_NS_FIELD_NUMBER: _ClassVar[int]
    header: Header
    device_session: int
    seq: _containers.RepeatedScalarFieldContainer[int]
    t_device_ns: _containers.RepeatedScalarFieldContainer[int]
    t_host_ns: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., device_session: _Optional[int] = ..., seq: _Optional[_Iterable[int]] = ..., t_device_ns: _Optional[_Iterable[int]] = ..., t_host_ns: _Optional[_Iterable[int]] = ...) -> None: ...

class RawBatch(_message.Message):
    __slots__ = ("header", "device_id", "nominal_rate_hz", "device_session", "seq", "t_device_ns", "t_host_ns", "adc_counts", "force_n", "flags")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    DEVICE_ID_FIELD_NUMBER: _ClassVar[int]
    NOMINAL_RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    DEVICE_SESSION_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    T_DEVICE_NS_FIELD_NUMBER: _ClassVar[int]
    T_HOST_NS_FIELD_NUMBER: _ClassVar[int]
    ADC_COUNTS_FIELD_NUMBER: _ClassVar[int]
    FORCE_N_FIELD_NUMBER: _ClassVar[int]
    FLAGS_FIELD_NUMBER: _ClassVar[int]
    header: Header
    device_id: str
    nominal_rate_hz: float
    device_session: int
    seq: _containers.RepeatedScalarFieldContainer[int]
    t_device_ns: _containers.RepeatedScalarFieldContainer[int]
    t_host_ns: _containers.RepeatedScalarFieldContainer[int]
    adc_counts: _containers.RepeatedScalarFieldContainer[int]
    force_n: _containers.RepeatedScalarFieldContainer[float]
    flags: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., device_id: _Optional[str] = ..., nominal_rate_hz: _Optional[float] = ..., device_session: _Optional[int] = ..., seq: _Optional[_Iterable[int]] = ..., t_device_ns: _Optional[_Iterable[int]] = ..., t_host_ns: _Optional[_Iterable[int]] = ..., adc_counts: _Optional[_Iterable[int]] = ..., force_n: _Optional[_Iterable[float]] = ..., flags: _Optional[_Iterable[int]] = ...) -> None: ...

class KinematicsBatch(_message.Message):
    __slots__ = ("header", "device_session", "seq", "t_device_ns", "t_host_ns", "theta_rad", "omega_rad_s", "alpha_rad_s2", "band_length_m", "band_rate_m_s", "rope_force_n", "rope_power_w", "flags")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    DEVICE_SESSION_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    T_DEVICE_NS_FIELD_NUMBER: _ClassVar[int]
    T_HOST_NS_FIELD_NUMBER: _ClassVar[int]
    THETA_RAD_FIELD_NUMBER: _ClassVar[int]
    OMEGA_RAD_S_FIELD_NUMBER: _ClassVar[int]
    ALPHA_RAD_S2_FIELD_NUMBER: _ClassVar[int]
    BAND_LENGTH_M_FIELD_NUMBER: _ClassVar[int]
    BAND_RATE_M_S_FIELD_NUMBER: _ClassVar[int]
    ROPE_FORCE_N_FIELD_NUMBER: _ClassVar[int]
    ROPE_POWER_W_FIELD_NUMBER: _ClassVar[int]
    FLAGS_FIELD_NUMBER: _ClassVar[int]
    header: Header
    device_session: int
    seq: _containers.RepeatedScalarFieldContainer[int]
    t_device_ns: _containers.RepeatedScalarFieldContainer[int]
    t_host_ns: _containers.RepeatedScalarFieldContainer[int]
    theta_rad: _containers.RepeatedScalarFieldContainer[float]
    omega_rad_s: _containers.RepeatedScalarFieldContainer[float]
    alpha_rad_s2: _containers.RepeatedScalarFieldContainer[float]
    band_length_m: _containers.RepeatedScalarFieldContainer[float]
    band_rate_m_s: _containers.RepeatedScalarFieldContainer[float]
    rope_force_n: _containers.RepeatedScalarFieldContainer[float]
    rope_power_w: _containers.RepeatedScalarFieldContainer[float]
    flags: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., device_session: _Optional[int] = ..., seq: _Optional[_Iterable[int]] = ..., t_device_ns: _Optional[_Iterable[int]] = ..., t_host_ns: _Optional[_Iterable[int]] = ..., theta_rad: _Optional[_Iterable[float]] = ..., omega_rad_s: _Optional[_Iterable[float]] = ..., alpha_rad_s2: _Optional[_Iterable[float]] = ..., band_length_m: _Optional[_Iterable[float]] = ..., band_rate_m_s: _Optional[_Iterable[float]] = ..., rope_force_n: _Optional[_Iterable[float]] = ..., rope_power_w: _Optional[_Iterable[float]] = ..., flags: _Optional[_Iterable[int]] = ...) -> None: ...

class MuscleBatch(_message.Message):
    __slots__ = ("header", "device_session", "seq", "t_device_ns", "t_host_ns", "muscle_names", "mt_length_m", "moment_arm_m", "force_n", "active_n", "passive_n", "fiber_length_m", "fiber_velocity_m_s", "activation", "active_power_w", "passive_power_w", "work_j", "fiber_length_change_m", "solver_status", "moment_residual_nm", "flags")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    DEVICE_SESSION_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    T_DEVICE_NS_FIELD_NUMBER: _ClassVar[int]
    T_HOST_NS_FIELD_NUMBER: _ClassVar[int]
    MUSCLE_NAMES_FIELD_NUMBER: _ClassVar[int]
    MT_LENGTH_M_FIELD_NUMBER: _ClassVar[int]
    MOMENT_ARM_M_FIELD_NUMBER: _ClassVar[int]
    FORCE_N_FIELD_NUMBER: _ClassVar[int]
    ACTIVE_N_FIELD_NUMBER: _ClassVar[int]
    PASSIVE_N_FIELD_NUMBER: _ClassVar[int]
    FIBER_LENGTH_M_FIELD_NUMBER: _ClassVar[int]
    FIBER_VELOCITY_M_S_FIELD_NUMBER: _ClassVar[int]
    ACTIVATION_FIELD_NUMBER: _ClassVar[int]
    ACTIVE_POWER_W_FIELD_NUMBER: _ClassVar[int]
    PASSIVE_POWER_W_FIELD_NUMBER: _ClassVar[int]
    WORK_J_FIELD_NUMBER: _ClassVar[int]
    FIBER_LENGTH_CHANGE_M_FIELD_NUMBER: _ClassVar[int]
    SOLVER_STATUS_FIELD_NUMBER: _ClassVar[int]
    MOMENT_RESIDUAL_NM_FIELD_NUMBER: _ClassVar[int]
    FLAGS_FIELD_NUMBER: _ClassVar[int]
    header: Header
    device_session: int
    seq: _containers.RepeatedScalarFieldContainer[int]
    t_device_ns: _containers.RepeatedScalarFieldContainer[int]
    t_host_ns: _containers.RepeatedScalarFieldContainer[int]
    muscle_names: _containers.RepeatedScalarFieldContainer[str]
    mt_length_m: _containers.RepeatedScalarFieldContainer[float]
    moment_arm_m: _containers.RepeatedScalarFieldContainer[float]
    force_n: _containers.RepeatedScalarFieldContainer[float]
    active_n: _containers.RepeatedScalarFieldContainer[float]
    passive_n: _containers.RepeatedScalarFieldContainer[float]
    fiber_length_m: _containers.RepeatedScalarFieldContainer[float]
    fiber_velocity_m_s: _containers.RepeatedScalarFieldContainer[float]
    activation: _containers.RepeatedScalarFieldContainer[float]
    active_power_w: _containers.RepeatedScalarFieldContainer[float]
    passive_power_w: _containers.RepeatedScalarFieldContainer[float]
    work_j: _containers.RepeatedScalarFieldContainer[float]
    fiber_length_change_m: _containers.RepeatedScalarFieldContainer[float]
    solver_status: _containers.RepeatedScalarFieldContainer[int]
    moment_residual_nm: _containers.RepeatedScalarFieldContainer[float]
    flags: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., device_session: _Optional[int] = ..., seq: _Optional[_Iterable[int]] = ..., t_device_ns: _Optional[_Iterable[int]] = ..., t_host_ns: _Optional[_Iterable[int]] = ..., muscle_names: _Optional[_Iterable[str]] = ..., mt_length_m: _Optional[_Iterable[float]] = ..., moment_arm_m: _Optional[_Iterable[float]] = ..., force_n: _Optional[_Iterable[float]] = ..., active_n: _Optional[_Iterable[float]] = ..., passive_n: _Optional[_Iterable[float]] = ..., fiber_length_m: _Optional[_Iterable[float]] = ..., fiber_velocity_m_s: _Optional[_Iterable[float]] = ..., activation: _Optional[_Iterable[float]] = ..., active_power_w: _Optional[_Iterable[float]] = ..., passive_power_w: _Optional[_Iterable[float]] = ..., work_j: _Optional[_Iterable[float]] = ..., fiber_length_change_m: _Optional[_Iterable[float]] = ..., solver_status: _Optional[_Iterable[int]] = ..., moment_residual_nm: _Optional[_Iterable[float]] = ..., flags: _Optional[_Iterable[int]] = ...) -> None: ...

class LoadStats(_message.Message):
    __slots__ = ("name", "work_j", "max_length_change_m", "mean_force_n", "max_force_n", "concentric_work_j", "eccentric_work_j", "net_work_j")
    NAME_FIELD_NUMBER: _ClassVar[int]
    WORK_J_FIELD_NUMBER: _ClassVar[int]
    MAX_LENGTH_CHANGE_M_FIELD_NUMBER: _ClassVar[int]
    MEAN_FORCE_N_FIELD_NUMBER: _ClassVar[int]
    MAX_FORCE_N_FIELD_NUMBER: _ClassVar[int]
    CONCENTRIC_WORK_J_FIELD_NUMBER: _ClassVar[int]
    ECCENTRIC_WORK_J_FIELD_NUMBER: _ClassVar[int]
    NET_WORK_J_FIELD_NUMBER: _ClassVar[int]
    name: str
    work_j: float
    max_length_change_m: float
    mean_force_n: float
    max_force_n: float
    concentric_work_j: float
    eccentric_work_j: float
    net_work_j: float
    def __init__(self, name: _Optional[str] = ..., work_j: _Optional[float] = ..., max_length_change_m: _Optional[float] = ..., mean_force_n: _Optional[float] = ..., max_force_n: _Optional[float] = ..., concentric_work_j: _Optional[float] = ..., eccentric_work_j: _Optional[float] = ..., net_work_j: _Optional[float] = ...) -> None: ...

class GroupVelocity(_message.Message):
    __slots__ = ("group", "mean_fiber_velocity_m_s", "peak_shortening_velocity_m_s")
    GROUP_FIELD_NUMBER: _ClassVar[int]
    MEAN_FIBER_VELOCITY_M_S_FIELD_NUMBER: _ClassVar[int]
    PEAK_SHORTENING_VELOCITY_M_S_FIELD_NUMBER: _ClassVar[int]
    group: int
    mean_fiber_velocity_m_s: float
    peak_shortening_velocity_m_s: float
    def __init__(self, group: _Optional[int] = ..., mean_fiber_velocity_m_s: _Optional[float] = ..., peak_shortening_velocity_m_s: _Optional[float] = ...) -> None: ...

class RepetitionSummary(_message.Message):
    __slots__ = ("set_index", "rep_index", "t_start_device_ns", "t_end_device_ns", "range_of_motion_rad", "peak_concentric_omega_rad_s", "mean_concentric_omega_rad_s", "velocity_loss_pct", "time_under_tension_s", "peak_rope_force_n", "concentric_duration_s", "eccentric_duration_s", "loads", "theta_min_rad", "theta_max_rad", "mean_rope_force_n", "mean_concentric_bra_velocity_m_s", "bra_velocity_loss_pct")
    SET_INDEX_FIELD_NUMBER: _ClassVar[int]
    REP_INDEX_FIELD_NUMBER: _ClassVar[int]
    T_START_DEVICE_NS_FIELD_NUMBER: _ClassVar[int]
    T_END_DEVICE_NS_FIELD_NUMBER: _ClassVar[int]
    RANGE_OF_MOTION_RAD_FIELD_NUMBER: _ClassVar[int]
    PEAK_CONCENTRIC_OMEGA_RAD_S_FIELD_NUMBER: _ClassVar[int]
    MEAN_CONCENTRIC_OMEGA_RAD_S_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_LOSS_PCT_FIELD_NUMBER: _ClassVar[int]
    TIME_UNDER_TENSION_S_FIELD_NUMBER: _ClassVar[int]
    PEAK_ROPE_FORCE_N_FIELD_NUMBER: _ClassVar[int]
    CONCENTRIC_DURATION_S_FIELD_NUMBER: _ClassVar[int]
    ECCENTRIC_DURATION_S_FIELD_NUMBER: _ClassVar[int]
    LOADS_FIELD_NUMBER: _ClassVar[int]
    THETA_MIN_RAD_FIELD_NUMBER: _ClassVar[int]
    THETA_MAX_RAD_FIELD_NUMBER: _ClassVar[int]
    MEAN_ROPE_FORCE_N_FIELD_NUMBER: _ClassVar[int]
    MEAN_CONCENTRIC_BRA_VELOCITY_M_S_FIELD_NUMBER: _ClassVar[int]
    BRA_VELOCITY_LOSS_PCT_FIELD_NUMBER: _ClassVar[int]
    set_index: int
    rep_index: int
    t_start_device_ns: int
    t_end_device_ns: int
    range_of_motion_rad: float
    peak_concentric_omega_rad_s: float
    mean_concentric_omega_rad_s: float
    velocity_loss_pct: float
    time_under_tension_s: float
    peak_rope_force_n: float
    concentric_duration_s: float
    eccentric_duration_s: float
    loads: _containers.RepeatedCompositeFieldContainer[LoadStats]
    theta_min_rad: float
    theta_max_rad: float
    mean_rope_force_n: float
    mean_concentric_bra_velocity_m_s: float
    bra_velocity_loss_pct: float
    def __init__(self, set_index: _Optional[int] = ..., rep_index: _Optional[int] = ..., t_start_device_ns: _Optional[int] = ..., t_end_device_ns: _Optional[int] = ..., range_of_motion_rad: _Optional[float] = ..., peak_concentric_omega_rad_s: _Optional[float] = ..., mean_concentric_omega_rad_s: _Optional[float] = ..., velocity_loss_pct: _Optional[float] = ..., time_under_tension_s: _Optional[float] = ..., peak_rope_force_n: _Optional[float] = ..., concentric_duration_s: _Optional[float] = ..., eccentric_duration_s: _Optional[float] = ..., loads: _Optional[_Iterable[_Union[LoadStats, _Mapping]]] = ..., theta_min_rad: _Optional[float] = ..., theta_max_rad: _Optional[float] = ..., mean_rope_force_n: _Optional[float] = ..., mean_concentric_bra_velocity_m_s: _Optional[float] = ..., bra_velocity_loss_pct: _Optional[float] = ...) -> None: ...

class SetSummary(_message.Message):
    __slots__ = ("set_index", "t_start_device_ns", "t_end_device_ns", "repetitions", "loads", "groups", "peak_omega_rad_s", "max_velocity_loss_pct", "t_closed_device_ns")
    SET_INDEX_FIELD_NUMBER: _ClassVar[int]
    T_START_DEVICE_NS_FIELD_NUMBER: _ClassVar[int]
    T_END_DEVICE_NS_FIELD_NUMBER: _ClassVar[int]
    REPETITIONS_FIELD_NUMBER: _ClassVar[int]
    LOADS_FIELD_NUMBER: _ClassVar[int]
    GROUPS_FIELD_NUMBER: _ClassVar[int]
    PEAK_OMEGA_RAD_S_FIELD_NUMBER: _ClassVar[int]
    MAX_VELOCITY_LOSS_PCT_FIELD_NUMBER: _ClassVar[int]
    T_CLOSED_DEVICE_NS_FIELD_NUMBER: _ClassVar[int]
    set_index: int
    t_start_device_ns: int
    t_end_device_ns: int
    repetitions: int
    loads: _containers.RepeatedCompositeFieldContainer[LoadStats]
    groups: _containers.RepeatedCompositeFieldContainer[GroupVelocity]
    peak_omega_rad_s: float
    max_velocity_loss_pct: float
    t_closed_device_ns: int
    def __init__(self, set_index: _Optional[int] = ..., t_start_device_ns: _Optional[int] = ..., t_end_device_ns: _Optional[int] = ..., repetitions: _Optional[int] = ..., loads: _Optional[_Iterable[_Union[LoadStats, _Mapping]]] = ..., groups: _Optional[_Iterable[_Union[GroupVelocity, _Mapping]]] = ..., peak_omega_rad_s: _Optional[float] = ..., max_velocity_loss_pct: _Optional[float] = ..., t_closed_device_ns: _Optional[int] = ...) -> None: ...

class Summary(_message.Message):
    __slots__ = ("header", "repetition", "set")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    REPETITION_FIELD_NUMBER: _ClassVar[int]
    SET_FIELD_NUMBER: _ClassVar[int]
    header: Header
    repetition: RepetitionSummary
    set: SetSummary
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., repetition: _Optional[_Union[RepetitionSummary, _Mapping]] = ..., set: _Optional[_Union[SetSummary, _Mapping]] = ...) -> None: ...

class Cue(_message.Message):
    __slots__ = ("header", "kind", "active", "set_number", "repetition_number", "measure", "velocity_loss_pct", "velocity_loss_stop_pct", "range_of_motion_rad", "target_range_of_motion_rad", "repetitions", "prescribed_repetitions", "raised_t_device_ns", "cleared_t_device_ns", "text", "cleared_by_repetition_number")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    ACTIVE_FIELD_NUMBER: _ClassVar[int]
    SET_NUMBER_FIELD_NUMBER: _ClassVar[int]
    REPETITION_NUMBER_FIELD_NUMBER: _ClassVar[int]
    MEASURE_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_LOSS_PCT_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_LOSS_STOP_PCT_FIELD_NUMBER: _ClassVar[int]
    RANGE_OF_MOTION_RAD_FIELD_NUMBER: _ClassVar[int]
    TARGET_RANGE_OF_MOTION_RAD_FIELD_NUMBER: _ClassVar[int]
    REPETITIONS_FIELD_NUMBER: _ClassVar[int]
    PRESCRIBED_REPETITIONS_FIELD_NUMBER: _ClassVar[int]
    RAISED_T_DEVICE_NS_FIELD_NUMBER: _ClassVar[int]
    CLEARED_T_DEVICE_NS_FIELD_NUMBER: _ClassVar[int]
    TEXT_FIELD_NUMBER: _ClassVar[int]
    CLEARED_BY_REPETITION_NUMBER_FIELD_NUMBER: _ClassVar[int]
    header: Header
    kind: CueKind
    active: bool
    set_number: int
    repetition_number: int
    measure: VelocityLossMeasure
    velocity_loss_pct: float
    velocity_loss_stop_pct: float
    range_of_motion_rad: float
    target_range_of_motion_rad: float
    repetitions: int
    prescribed_repetitions: int
    raised_t_device_ns: int
    cleared_t_device_ns: int
    text: str
    cleared_by_repetition_number: int
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., kind: _Optional[_Union[CueKind, str]] = ..., active: _Optional[bool] = ..., set_number: _Optional[int] = ..., repetition_number: _Optional[int] = ..., measure: _Optional[_Union[VelocityLossMeasure, str]] = ..., velocity_loss_pct: _Optional[float] = ..., velocity_loss_stop_pct: _Optional[float] = ..., range_of_motion_rad: _Optional[float] = ..., target_range_of_motion_rad: _Optional[float] = ..., repetitions: _Optional[int] = ..., prescribed_repetitions: _Optional[int] = ..., raised_t_device_ns: _Optional[int] = ..., cleared_t_device_ns: _Optional[int] = ..., text: _Optional[str] = ..., cleared_by_repetition_number: _Optional[int] = ...) -> None: ...

class Setup(_message.Message):
    __slots__ = ("header", "toml", "sha256", "revision", "origin")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    TOML_FIELD_NUMBER: _ClassVar[int]
    SHA256_FIELD_NUMBER: _ClassVar[int]
    REVISION_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_FIELD_NUMBER: _ClassVar[int]
    header: Header
    toml: str
    sha256: str
    revision: int
    origin: str
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., toml: _Optional[str] = ..., sha256: _Optional[str] = ..., revision: _Optional[int] = ..., origin: _Optional[str] = ...) -> None: ...

class Status(_message.Message):
    __slots__ = ("header", "service", "instance", "level", "text", "counters", "gauges", "uptime_ns", "beds")
    class CountersEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    class GaugesEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    HEADER_FIELD_NUMBER: _ClassVar[int]
    SERVICE_FIELD_NUMBER: _ClassVar[int]
    INSTANCE_FIELD_NUMBER: _ClassVar[int]
    LEVEL_FIELD_NUMBER: _ClassVar[int]
    TEXT_FIELD_NUMBER: _ClassVar[int]
    COUNTERS_FIELD_NUMBER: _ClassVar[int]
    GAUGES_FIELD_NUMBER: _ClassVar[int]
    UPTIME_NS_FIELD_NUMBER: _ClassVar[int]
    BEDS_FIELD_NUMBER: _ClassVar[int]
    header: Header
    service: str
    instance: str
    level: Level
    text: str
    counters: _containers.ScalarMap[str, int]
    gauges: _containers.ScalarMap[str, float]
    uptime_ns: int
    beds: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., service: _Optional[str] = ..., instance: _Optional[str] = ..., level: _Optional[_Union[Level, str]] = ..., text: _Optional[str] = ..., counters: _Optional[_Mapping[str, int]] = ..., gauges: _Optional[_Mapping[str, float]] = ..., uptime_ns: _Optional[int] = ..., beds: _Optional[_Iterable[str]] = ...) -> None: ...

class Alarm(_message.Message):
    __slots__ = ("header", "condition", "kind", "priority", "active", "text", "since_ns")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    CONDITION_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    PRIORITY_FIELD_NUMBER: _ClassVar[int]
    ACTIVE_FIELD_NUMBER: _ClassVar[int]
    TEXT_FIELD_NUMBER: _ClassVar[int]
    SINCE_NS_FIELD_NUMBER: _ClassVar[int]
    header: Header
    condition: str
    kind: AlarmKind
    priority: AlarmPriority
    active: bool
    text: str
    since_ns: int
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., condition: _Optional[str] = ..., kind: _Optional[_Union[AlarmKind, str]] = ..., priority: _Optional[_Union[AlarmPriority, str]] = ..., active: _Optional[bool] = ..., text: _Optional[str] = ..., since_ns: _Optional[int] = ...) -> None: ...

class Event(_message.Message):
    __slots__ = ("header", "kind", "key", "first_seq", "last_seq", "text")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    KEY_FIELD_NUMBER: _ClassVar[int]
    FIRST_SEQ_FIELD_NUMBER: _ClassVar[int]
    LAST_SEQ_FIELD_NUMBER: _ClassVar[int]
    TEXT_FIELD_NUMBER: _ClassVar[int]
    header: Header
    kind: str
    key: str
    first_seq: int
    last_seq: int
    text: str
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., kind: _Optional[str] = ..., key: _Optional[str] = ..., first_seq: _Optional[int] = ..., last_seq: _Optional[int] = ..., text: _Optional[str] = ...) -> None: ...

class CommandRequest(_message.Message):
    __slots__ = ("header", "verb", "setup_toml")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    VERB_FIELD_NUMBER: _ClassVar[int]
    SETUP_TOML_FIELD_NUMBER: _ClassVar[int]
    header: Header
    verb: str
    setup_toml: str
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., verb: _Optional[str] = ..., setup_toml: _Optional[str] = ...) -> None: ...

class CommandReply(_message.Message):
    __slots__ = ("header", "ok", "error", "detail")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    OK_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    header: Header
    ok: bool
    error: str
    detail: str
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., ok: _Optional[bool] = ..., error: _Optional[str] = ..., detail: _Optional[str] = ...) -> None: ...
