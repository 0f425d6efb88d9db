"""Leg-kinematics + IMU estimator: unit tests on synthetic inputs, and the controller balancing on it."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from agile_nav.control.estimator import ContactPhase, EstimatorSettings, LegImuEstimator, stance_trust
from agile_nav.control.gait import GaitScheduler, trot
from agile_nav.control.robot_model import RobotModel
from agile_nav.control.state import EstimatorSource, make_state_source
from agile_nav.robot import model as robot
from agile_nav.sim.imu import ImuSample

DT = 0.002
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
AT_REST = np.array([0.0, 0.0, 9.81])  # specific force of a level body at rest


@pytest.fixture(scope="module")
def model():
    return RobotModel()


def test_trust_is_zero_in_swing_smooth_at_the_phase_ends_and_full_while_standing():
    phase = ContactPhase(np.array([True, True, True, False]), np.array([0.0, 0.025, 0.1, 0.0]),
                         np.array([0.1, 0.1, 0.025, 0.0]))
    trust = stance_trust(phase, 0.05)
    assert trust[0] == 0.0 and trust[3] == 0.0
    assert trust[1] == pytest.approx(0.5) and trust[2] == pytest.approx(0.5)
    assert np.all(stance_trust(ContactPhase.standing(), 0.05) == 1.0)
    gait = GaitScheduler(trot(0.4, 0.5))
    assert np.all(stance_trust(ContactPhase.from_gait(gait), 0.05) == 1.0)  # standing
    gait.request(True)
    gait.advance(0.1)  # a quarter cycle: FR/RL mid-stance, FL/RR mid-swing
    trust = stance_trust(ContactPhase.from_gait(gait), 0.05)
    assert trust.tolist() == [0.0, 1.0, 1.0, 0.0]


def test_standing_still_the_estimate_does_not_drift_and_the_gyro_bias_is_learned(model):
    rng = np.random.default_rng(1)
    est = LegImuEstimator(EstimatorSettings(), model, start_xy=(1.0, -2.0))
    bias = np.array([0.01, -0.02, 0.005])
    for k in range(2500):  # 5 s
        e = est.update(k * DT, LEVEL, bias + rng.normal(0, 0.005, 3), AT_REST + rng.normal(0, 0.05, 3) + 0.02,
                       robot.STANDING_Q, np.zeros(12), ContactPhase.standing())
    assert np.allclose(e.pos, [1.0, -2.0, robot.STANDING_HEIGHT], atol=2e-3)
    assert np.linalg.norm(e.lin_vel) < 2e-3
    assert np.allclose(e.gyro_bias, bias, atol=1e-3) and np.linalg.norm(e.ang_vel) < 0.01
    assert np.allclose(e.feet[:, 2], robot.FOOT_RADIUS, atol=1e-3)


def _leg_ik(model, base_pos, feet_world, q):
    """Joint angles putting the feet at feet_world for a level base at base_pos (Newton on the legs)."""
    q = q.copy()
    for _ in range(20):
        kin = model.update(base_pos, LEVEL, np.zeros(3), np.zeros(3), q, np.zeros(12))
        err = feet_world - kin.feet
        if np.abs(err).max() < 1e-10:
            break
        for i in range(4):
            J = kin.J_feet[3 * i:3 * i + 3, 6 + 3 * i:9 + 3 * i]
            q[3 * i:3 * i + 3] += np.linalg.solve(J, err[i])
    return q


def _ramp_to(v, t, t0=0.1, T=0.1):
    """Base displacement, velocity and acceleration: at rest until t0, smoothly up to v by t0 + T, then v."""
    u = min(max((t - t0) / T, 0.0), 1.0)
    shift = (u ** 3 - u ** 4 / 2) * T + max(t - t0 - T, 0.0)
    return v * shift, v * (3 * u * u - 2 * u ** 3), v * (6 * u - 6 * u * u) / T


def test_a_constant_velocity_motion_over_planted_feet_is_tracked(model):
    v = np.array([0.3, 0.1, 0.0])
    start = np.array([0.0, 0.0, robot.STANDING_HEIGHT])
    feet = model.update(start, LEVEL, np.zeros(3), np.zeros(3), robot.STANDING_Q, np.zeros(12)).feet.copy()
    # no sphere rolling (the feet are points here), the ground at their height
    est = LegImuEstimator(EstimatorSettings(foot_radius=0.0, ground_height=float(feet[0, 2])), model)
    q_prev = robot.STANDING_Q.copy()
    phase = ContactPhase(np.ones(4, dtype=bool), np.full(4, 1.0), np.full(4, 1.0))
    vel_err, pos_err = [], []
    for k in range(250):  # 0.5 s: still, ramp up, then 0.3 s at 0.3 m/s forward and 0.1 m/s left over fixed feet
        t = k * DT
        shift, vel, acc = _ramp_to(v, t)
        q = _leg_ik(model, start + shift, feet, q_prev)
        dq = (q - q_prev) / DT if k else np.zeros(12)
        q_prev = q
        e = est.update(t, LEVEL, np.zeros(3), AT_REST + acc, q, dq, phase)
        vel_err.append(e.lin_vel - vel)
        pos_err.append(e.pos - start - shift)
    assert np.abs(vel_err).max() < 0.01   # backward differences of the joints lag the truth by dt / 2
    assert np.abs(vel_err[120:]).max() < 2e-3 and np.abs(pos_err).max() < 2e-3


def test_swing_feet_follow_the_kinematics_without_moving_the_base(model):
    est = LegImuEstimator(EstimatorSettings(), model)
    for k in range(50):
        e0 = est.update(k * DT, LEVEL, np.zeros(3), AT_REST, robot.STANDING_Q, np.zeros(12), ContactPhase.standing())
    phase = ContactPhase(np.array([False, True, True, False]), np.array([0, 1.0, 1.0, 0]), np.array([0, 1.0, 1.0, 0]))
    q = robot.STANDING_Q.copy()
    q[1] -= 0.4  # FL thigh swings forward ...
    q[10] -= 0.4  # ... and RR too
    for k in range(50, 100):
        e = est.update(k * DT, LEVEL, np.zeros(3), AT_REST, q, np.zeros(12), phase)
    rel, _, _ = est.foot_kinematics(LEVEL, np.zeros(3), q, np.zeros(12))
    assert np.allclose(e.feet[0], e.pos + rel[0], atol=1e-3) and e.feet[0, 0] > e0.feet[0, 0] + 0.05
    assert np.allclose(e.pos, e0.pos, atol=2e-3)


def test_a_nan_input_is_rejected_with_a_clear_error_and_the_filter_keeps_going(model):
    source = make_state_source("estimator", model=model)
    assert isinstance(source, EstimatorSource) and source.name == "estimator" and source.state() is None
    imu = ImuSample(LEVEL, np.zeros(3), AT_REST)
    for k in range(100):
        st = source.update(k * DT, imu, robot.STANDING_Q, np.zeros(12), ContactPhase.standing())
    bad_q = robot.STANDING_Q.copy()
    bad_q[4] = np.nan
    with pytest.raises(ValueError, match="q is not finite"):
        source.update(100 * DT, imu, bad_q, np.zeros(12), ContactPhase.standing())
    with pytest.raises(ValueError, match="linear_acceleration is not finite"):
        source.update(100 * DT, ImuSample(LEVEL, np.zeros(3), np.array([0, np.inf, 9.81])), robot.STANDING_Q,
                      np.zeros(12), ContactPhase.standing())
    with pytest.raises(ValueError, match="before the last sample"):
        source.update(50 * DT, imu, robot.STANDING_Q, np.zeros(12), ContactPhase.standing())
    assert source.state() is st and source.estimator.rejected == 3
    after = source.update(101 * DT, imu, robot.STANDING_Q, np.zeros(12), ContactPhase.standing())
    assert after.is_finite() and np.allclose(after.pos, st.pos, atol=1e-3) and np.linalg.norm(after.lin_vel) < 1e-3


def _about_x(angle):
    return np.array([np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0])


def test_an_imu_sample_older_than_the_joints_is_carried_to_their_time(model):
    """The node steps on a joint state before that period's /imu arrives (250 Hz against 500 Hz: the sample is
    4 ms old at even steps, 2 ms at odd ones). A body rolling with a constant angular acceleration: with the
    sample's stamp the estimate's roll rate and roll are those of the joint state's time, without it they lag."""
    alpha = 5.0  # rad/s^2 about x: roll rate alpha t, roll alpha t^2 / 2
    walking = ContactPhase(np.ones(4, dtype=bool), np.full(4, 1.0), np.full(4, 1.0))  # no gyro-bias learning
    results = {}
    for name, settings in (("stamped", EstimatorSettings()),
                           ("held", EstimatorSettings(imu_extrapolation=False, gyro_extrapolation=0.0))):
        source = EstimatorSource(settings, model)
        rate_err, roll_err = [], []
        for k in range(2, 100):
            t = k * DT
            t_imu = (k - 2 if k % 2 == 0 else k - 1) * DT  # the newest sample that has arrived
            imu = SimpleNamespace(t=t_imu, orientation=_about_x(alpha * t_imu ** 2 / 2),
                                  angular_velocity=np.array([alpha * t_imu, 0.0, 0.0]), linear_acceleration=AT_REST)
            st = source.update(t, imu, robot.STANDING_Q, np.zeros(12), walking)
            if k > 4:  # two distinct samples give the gyro's slope
                rate_err.append(abs(st.ang_vel[0] - alpha * t))
                roll_err.append(abs(2 * np.arctan2(st.quat[1], st.quat[0]) - alpha * t * t / 2))
        results[name] = (max(rate_err), max(roll_err))
    stamped, held = results["stamped"], results["held"]
    assert stamped[0] < 1e-9  # a linear ramp is extrapolated exactly
    assert held[0] == pytest.approx(alpha * 2 * DT, rel=1e-6)  # 4 ms (two periods) behind at the even steps
    assert stamped[1] < 1e-5 < 0.5 * held[1]


# ------------------------------------------------------------------------------- closed loop (MuJoCo)
from agile_nav.eval.harness import Profile, load_controller_config, run  # noqa: E402
from agile_nav.params import replace_leaves  # noqa: E402


class _Errors:
    """Estimate against the truth at the time it was made (the sim's state before the step)."""

    def __init__(self):
        self.vel, self.height = [], []
        self._truth = None

    def __call__(self, sim, ctl, source):
        est = source.state()
        if self._truth is not None:
            pos, v = self._truth
            self.vel.append(np.linalg.norm(est.lin_vel - v))
            self.height.append(abs(est.pos[2] - pos[2]))
        pos, _, v, _ = sim.base_state()
        self._truth = (pos, v)


@pytest.mark.parametrize("name, duration, command", [("stand", 3.0, None), ("trot", 6.0, (1.0, 0.0, 0.5))])
def test_the_controller_balances_on_the_estimator(name, duration, command):
    cfg = replace_leaves(load_controller_config(), {"state_source": "estimator"})
    errors = _Errors()
    m = run(Profile(name, duration, lambda t: command, settle=2.0), cfg, on_step=errors)
    assert not m["fell"], m["fall_reason"]
    assert np.sqrt(np.mean(np.square(errors.vel))) < 0.08 and max(errors.height) < 0.01
    if command is None:
        assert m["rmse_lin_raw"] < 0.02 and abs(m["mean_height"] - cfg.body_height) < 0.02
    else:
        assert m["rmse_lin"] < 0.1 and abs(m["mean_v"][0] - command[0]) < 0.1


def test_a_slipping_stance_foot_is_gated_out(model):
    """Standing still, one foot's joints report it sweeping at 1 m/s (a slip, or a foot the gait thinks
    down while it is still in the air): the chi-square gate drops that foot's velocity measurement, so the
    base velocity stays near zero; without the gate the foot drags the estimate along."""
    def run(gate):
        est = LegImuEstimator(EstimatorSettings(velocity_gate=gate), model)
        dq = np.zeros(12)
        for k in range(500):
            if k >= 250:
                dq[0:3] = [0.0, 3.0, -3.0]  # the first leg's thigh and calf swinging: ~1 m/s at the foot
            e = est.update(k * DT, LEVEL, np.zeros(3), AT_REST, robot.STANDING_Q, dq, ContactPhase.standing())
        return e, est
    gated, est = run(16.3)
    free, _ = run(0.0)
    assert np.linalg.norm(gated.lin_vel) < 0.05 and est.gated > 200
    assert np.linalg.norm(free.lin_vel) > 0.1


def test_feet_touching_down_sliding_do_not_pull_the_estimate_through_the_touchdown_trust_ramp(model):
    """The clutter mission's fall (flying trot): a diagonal pair comes into scheduled stance, the only stance
    feet, while their legs still sweep at ~1 m/s for 0.06 s (a foot still swinging, or sliding on touchdown),
    and the IMU says the body keeps its speed (here: at rest). Their trust is still ramping up, and a gate
    widened by the touchdown inflation passed them all the way up, dragging the estimate; gated on the
    full-trust noise they are out (every sweeping update) and the filter coasts on the IMU until they rest."""
    flight_trot = np.array([False, True, True, False])
    settings = EstimatorSettings()

    def worst_speed(gate_max_inflation):
        est = LegImuEstimator(EstimatorSettings(gate_max_inflation=gate_max_inflation), model)
        dq = np.zeros(12)
        worst = 0.0
        for k in range(300):
            t = k * DT
            if k < 250:
                phase = ContactPhase.standing()
            else:  # 0.1 s after touchdown: trust rises from 0 to 1 over the 0.05 s trust window and stays there
                since = (k - 250) * DT
                phase = ContactPhase(flight_trot, np.where(flight_trot, since, 0.0), np.where(flight_trot, 0.1, 0.0))
                # FR and RL thighs and calves sweeping (~1 m/s at each foot) for 0.06 s, then at rest
                dq[3:9] = [0.0, 6.0, -6.0] * 2 if k < 280 else 0.0
            e = est.update(t, LEVEL, np.zeros(3), AT_REST, robot.STANDING_Q, dq, phase)
            worst = max(worst, float(np.linalg.norm(e.lin_vel)))
        return worst, est
    strict, est = worst_speed(settings.gate_max_inflation)
    lenient, _ = worst_speed(1.0 + settings.trust_inflation)  # the whole inflation: the gate before the fix
    assert strict < 0.02 and est.gated == 2 * 30
    assert lenient > 0.2


def test_a_stance_foot_still_in_the_air_does_not_pull_the_base_height_down(model):
    """FL is in scheduled stance but its leg holds it 8 cm above the ground (a late touchdown after a stumble,
    as in the doorway fall of issue #16): the height gate takes it as swinging; without it, the foot's
    height measurement pulls the base estimate down by centimetres."""
    start = np.array([0.0, 0.0, robot.STANDING_HEIGHT])
    feet = model.update(start, LEVEL, np.zeros(3), np.zeros(3), robot.STANDING_Q, np.zeros(12)).feet.copy()
    feet[0, 2] += 0.08
    q_lifted = _leg_ik(model, start, feet, robot.STANDING_Q)
    phase = ContactPhase(np.ones(4, dtype=bool), np.full(4, 1.0), np.full(4, 1.0))

    def run(gate):
        est = LegImuEstimator(EstimatorSettings(height_gate=gate), model)
        for k in range(400):
            q = robot.STANDING_Q if k < 100 else q_lifted
            e = est.update(k * DT, LEVEL, np.zeros(3), AT_REST, q, np.zeros(12), phase)
        return e, est
    gated, est = run(10.8)
    free, _ = run(0.0)
    assert abs(gated.pos[2] - robot.STANDING_HEIGHT) < 3e-3 and est.lifted >= 290
    assert robot.STANDING_HEIGHT - free.pos[2] > 0.01


def test_when_every_stance_foot_slips_the_filter_coasts_on_the_imu(model):
    """All four feet report a 2.5 m/s sweep (the doorway stumble's feet) for 0.1 s while the base is at rest (the IMU says so): the filter
    coasts on the IMU for the whole slip; taking the feet back after 25 updates (the old resync) dragged it."""
    def run(resync):
        est = LegImuEstimator(EstimatorSettings(gate_resync=resync), model)
        dq = np.zeros(12)
        worst = 0.0
        for k in range(350):
            dq[:] = 0.0
            if 250 <= k < 300:
                dq[1::3], dq[2::3] = 18.0, -18.0  # every thigh and calf swinging: ~2.5 m/s at each foot
            e = est.update(k * DT, LEVEL, np.zeros(3), AT_REST, robot.STANDING_Q, dq, ContactPhase.standing())
            worst = max(worst, float(np.linalg.norm(e.lin_vel)))
        return worst
    assert run(250) < 0.05
    assert run(25) > 0.2


def test_the_mission_metric_skips_the_spawn_drop_and_estimates_outside_ground_truth():
    """`estimator_accuracy` (the mission report's figures): a 0.3 s spawn-drop transient (2 cm, 0.3 m/s off) and
    an estimate stamped before the first ground truth are not scored; the steady errors after them are."""
    from agile_nav.eval.metrics import MissionData, estimator_accuracy
    d = MissionData()
    d.t = np.arange(0.05, 5.0, 0.002)
    n = len(d.t)
    d.pose = np.column_stack([1.0 + np.maximum(d.t - 1.0, 0.0), np.zeros(n), np.zeros(n)])  # 1 m/s from t = 1 s
    d.twist = np.column_stack([(d.t > 1.0).astype(float), np.zeros(n), np.zeros(n)])
    d.z, d.rp, d.vz = np.full(n, 0.28), np.zeros((n, 2)), np.zeros(n)
    d.legged_t = np.arange(0.0, 5.0, 0.01)
    gx = np.interp(d.legged_t, d.t, d.pose[:, 0])
    drop = d.legged_t < 0.3
    d.legged = np.column_stack([gx, np.zeros_like(gx), 0.284 + 0.02 * drop, np.radians(np.full_like(gx, 0.3)),
                                np.zeros_like(gx), np.zeros_like(gx),
                                np.interp(d.legged_t, d.t, d.twist[:, 0]) + 0.03, np.zeros_like(gx), 0.3 * drop])
    e = estimator_accuracy(d)
    assert e["scored_from_s"] == pytest.approx(0.5)
    assert e["velocity_rmse_mps"] == pytest.approx(0.03, abs=1e-9)
    assert e["height_max_error_m"] == pytest.approx(0.004, abs=1e-9)
    assert e["roll_pitch_max_deg"] == pytest.approx(0.3, abs=1e-9)
    whole = estimator_accuracy(d, settle_s=0.0)  # the transient scored: what the report printed before
    assert whole["height_max_error_m"] == pytest.approx(0.024, abs=1e-9) and whole["velocity_rmse_mps"] > 0.05
