"""Rerun entity paths of the viewer, and the names, colours and groups of the series they hold.

Paths mirror the bus keys (``musclemon/<ward>/bed/<bed>/muscles`` → ``/<ward>/<bed>/muscles/...``):
one entity per plotted quantity, the seven muscles as seven named series of one entity
(docs/adr/0060-viewer-entity-layout.md). Nothing else in the viewer formats an entity path.
"""

from __future__ import annotations

from musclemon.ids import validate_id
from musclemon.model.patient_model import GROUPS, MUSCLES

__all__ = ["GROUPS", "MUSCLES"]

TIMELINE = "time"
"""The one timeline: the host UTC time of each sample (``t_host_ns``)."""

# One colour per muscle, in MUSCLES order (TRClg, TRClt, TRCm, BRA, BRD, BICl, BICs): extensors in
# blues, flexors in warm colours, so a glance tells the two apart.
MUSCLE_COLORS: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),
    (23, 190, 207),
    (148, 103, 189),
    (214, 39, 40),
    (255, 127, 14),
    (44, 160, 44),
    (188, 189, 34),
)
GROUP_NAMES: dict[int, str] = {g: f"{g}: {'+'.join(m)}" for g, m in GROUPS.items()}
GROUP_COLORS: dict[int, tuple[int, int, int]] = {
    1: (44, 160, 44),
    2: (31, 119, 180),
    3: (255, 127, 14),
    4: (214, 39, 40),
}

# Colours of the single-series plots; the browser test counts pixels of ANGLE_COLOR and FORCE_COLOR.
ANGLE_COLOR = (230, 0, 230)
OMEGA_COLOR = (140, 86, 75)
FORCE_COLOR = (0, 170, 255)
BAND_RATE_COLOR = (127, 127, 127)
VELOCITY_LOSS_COLOR = (255, 90, 0)
POWER_COLORS = ((0, 0, 0), (214, 39, 40), (31, 119, 180))  # rope, flexors, extensors
POWER_NAMES = ("rope", "flexors", "extensors")
BONE_COLOR = (60, 170, 60)
BAND_COLOR = (250, 200, 0)

# Kinematics entities: (leaf, message field, scale to display unit, series name, colour).
KINEMATICS_SERIES: tuple[tuple[str, str, float, str, tuple[int, int, int]], ...] = (
    ("theta_deg", "theta_rad", 57.29577951308232, "elbow angle θ (deg)", ANGLE_COLOR),
    ("omega_deg_s", "omega_rad_s", 57.29577951308232, "angular velocity ω (deg/s)", OMEGA_COLOR),
    ("rope_force_n", "rope_force_n", 1.0, "band force |F| (N)", FORCE_COLOR),
    ("band_rate_m_s", "band_rate_m_s", 1.0, "band length rate dL/dt (m/s)", BAND_RATE_COLOR),
)
# Muscle entities with seven named series: (leaf, MuscleSeries field, title).
MUSCLE_SERIES: tuple[tuple[str, str, str], ...] = (
    ("force", "force_n", "muscle-tendon force F_mt (N)"),
    ("active_force", "active_n", "active fibre force F_A (N)"),
    ("passive_force", "passive_n", "passive fibre force F_P (N)"),
    ("fiber_velocity", "fiber_velocity_m_s", "fibre velocity v_m (m/s, + shortening)"),
    ("active_power", "active_power_w", "active fibre power P_A (W)"),
    ("passive_power", "passive_power_w", "passive fibre power P_P (W)"),
    ("fiber_length_change", "fiber_length_change_m", "fibre length change Δl_m (m, since the set began)"),
    ("activation", "activation", "activation a (0-1)"),
)

FLEXORS = ("BRA", "BRD", "BICl", "BICs")
EXTENSORS = ("TRClg", "TRClt", "TRCm")


def bed_root(ward: str, bed: str) -> str:
    """``/<ward>/<bed>``: every entity of one bed lives below it."""
    return f"/{validate_id(ward, what='ward')}/{validate_id(bed, what='bed')}"


def kinematics_path(ward: str, bed: str, leaf: str) -> str:
    return f"{bed_root(ward, bed)}/kinematics/{leaf}"


def power_path(ward: str, bed: str) -> str:
    """Fig. 11's powers: band force, flexors, extensors (three named series, W)."""
    return f"{bed_root(ward, bed)}/kinematics/power_w"


def muscle_path(ward: str, bed: str, leaf: str) -> str:
    """``/<ward>/<bed>/muscles/<leaf>``: seven named series, one per muscle (MUSCLES order)."""
    return f"{bed_root(ward, bed)}/muscles/{leaf}"


def overview_path(ward: str, bed: str, leaf: str) -> str:
    """Downsampled series of the ward overview tile: ``theta_deg``, ``rope_force_n``, ``group_velocity``."""
    return f"{bed_root(ward, bed)}/overview/{leaf}"


def velocity_loss_path(ward: str, bed: str) -> str:
    """Velocity loss of each completed repetition (%), from the Summary stream."""
    return f"{bed_root(ward, bed)}/summary/velocity_loss_pct"


def status_path(ward: str, bed: str) -> str:
    """The tile's text: mode (live/replayed/demo), active alarms, latest rep's velocity loss."""
    return f"{bed_root(ward, bed)}/status"


def state_path(ward: str, bed: str) -> str:
    """The tile's state strip: a solid image in the colour of the bed's state (tiles.STATE_COLORS)."""
    return f"{bed_root(ward, bed)}/state"


def alarms_path(ward: str, bed: str) -> str:
    """Alarm log of the bed (TextLog with levels)."""
    return f"{bed_root(ward, bed)}/alarms"


def arm_path(ward: str, bed: str, part: str = "") -> str:
    """3-D arm (Figs. 5b, 13): ``bones``, ``muscles`` and ``band`` line strips below it."""
    base = f"{bed_root(ward, bed)}/arm"
    return f"{base}/{part}" if part else base


def ward_log_path(ward: str) -> str:
    """Ward-level messages of the viewer itself (decode errors, beds joining and leaving)."""
    return f"/{validate_id(ward, what='ward')}/viewer_log"


def clock_path(ward: str, part: str = "") -> str:
    """The station clock at the top of the ward tab: ``text`` (local time) and ``code`` (its colour code)."""
    base = f"/{validate_id(ward, what='ward')}/station_clock"
    return f"{base}/{part}" if part else base
