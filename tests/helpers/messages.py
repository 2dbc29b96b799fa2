"""One message of every contract type, every kind of field filled: for round trips and bus tests."""

from __future__ import annotations

from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb


def sample_message(cls):
    """A message of type ``cls`` with every kind of field filled."""
    h = codec.make_header(cls, ward="w1", bed="3", source="test/1", mode=pb.GENERATION_MODE_TEST, batch_seq=7)
    if cls is pb.RawBatch:
        return pb.RawBatch(
            header=h,
            device_id="hx-1",
            nominal_rate_hz=80.0,
            device_session=2,
            seq=[10, 11],
            t_device_ns=[1_000, 13_500_000],
            t_host_ns=[1_700_000_000_000_000_000, 1_700_000_000_012_500_000],
            adc_counts=[-5, 123456],
            force_n=[0.0, 12.5],
            flags=[0, pb.RAW_FLAG_GAP_BEFORE],
        )
    if cls is pb.KinematicsBatch:
        return pb.KinematicsBatch(
            header=h,
            seq=[1],
            t_device_ns=[2],
            t_host_ns=[3],
            theta_rad=[0.7],
            omega_rad_s=[0.8],
            alpha_rad_s2=[0.1],
            band_length_m=[0.9],
            band_rate_m_s=[0.05],
            rope_force_n=[12.0],
            rope_power_w=[-0.6],
            flags=[pb.ESTIMATE_FLAG_SLACK],
        )
    if cls is pb.MuscleBatch:
        m = pb.MuscleBatch(
            header=h,
            seq=[1, 2],
            t_device_ns=[1, 2],
            t_host_ns=[1, 2],
            solver_status=[1, 2],
            moment_residual_nm=[0.0, 1e-9],
            flags=[0, 0],
        )
        m.muscle_names.append("BRA")
        for f in codec.MUSCLE_ARRAYS:
            getattr(m, f).extend([0.5, 0.25])
        return m
    if cls is pb.Summary:
        return pb.Summary(
            header=h,
            repetition=pb.RepetitionSummary(
                set_index=1, rep_index=2, velocity_loss_pct=12.5, loads=[pb.LoadStats(name="rope", work_j=-6.2)]
            ),
        )
    if cls is pb.Setup:
        return pb.Setup(header=h, toml="[geometry]\n", sha256="ab", revision=3, origin="test")
    if cls is pb.Status:
        st = pb.Status(header=h, service="estimator", instance="i", level=pb.LEVEL_WARNING, text="ok", beds=["3"])
        st.counters["samples"] = 10
        st.gauges["samples_per_s"] = 99.5
        return st
    if cls is pb.Alarm:
        return pb.Alarm(
            header=h,
            condition="bed_offline",
            kind=pb.ALARM_KIND_TECHNICAL,
            priority=pb.ALARM_PRIORITY_HIGH,
            active=True,
            text="bed 3 offline",
            since_ns=5,
        )
    if cls is pb.Cue:
        return pb.Cue(
            header=h,
            kind=pb.CUE_KIND_VELOCITY_LOSS,
            active=False,
            set_number=1,
            repetition_number=4,
            measure=pb.VELOCITY_LOSS_MEASURE_MUSCLE,
            velocity_loss_pct=23.5,
            velocity_loss_stop_pct=20.0,
            range_of_motion_rad=1.6,
            repetitions=4,
            raised_t_device_ns=9_000_000_000,
            cleared_t_device_ns=21_000_000_000,
            text="end the set",
        )
    if cls is pb.Event:
        return pb.Event(header=h, kind="gap", key="musclemon/w1/bed/3/raw", first_seq=5, last_seq=9)
    if cls is pb.CommandRequest:
        return pb.CommandRequest(header=h, verb="retare")
    if cls is pb.CommandReply:
        return pb.CommandReply(header=h, ok=False, error="setup rejected: geometry.L1_mm is missing")
    raise AssertionError(f"no sample for {cls}")


ALL = codec.message_types()
