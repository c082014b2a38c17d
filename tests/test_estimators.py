"""Plain unit tests of the estimators: registry, config loading, the interface contract, each rule's details."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from guider_viz.errors import ConfigError
from guider_viz.intent import (
    ESTIMATOR_NAMES,
    ApproachAxis,
    DraganEstimator,
    Estimator,
    GateEvent,
    GateTapes,
    GuiderConfig,
    GuiderEstimator,
    IntentConfig,
    JavdaniConfig,
    JavdaniEstimator,
    MotionConfig,
    MotionGate,
    VelocityAngleEstimator,
    VosaEstimator,
    belief_trace,
    intent_config_from_dict,
    load_intent_config,
    make_estimator,
)
from guider_viz.types import Candidate, CandidateKind

MS = 1_000_000
ANCHORS = np.array([[0.5, -0.04, 0.03], [0.5, 0.0, 0.03], [0.5, 0.04, 0.03]])


def candidates(anchors: np.ndarray = ANCHORS, approach: np.ndarray | None = None) -> list[Candidate]:
    axis = np.array([0.0, 0.0, -1.0]) if approach is None else approach
    return [
        Candidate(
            k,
            CandidateKind.GRASP_REGION,
            k,
            np.zeros((1, 1), bool),
            np.zeros((1, 3)),
            a,
            axis,
            0.04,
            1.0 / len(anchors),
        )
        for k, a in enumerate(anchors)
    ]


def approach(est: Estimator, goal: np.ndarray, start=(0.4, 0.0, 0.3), n: int = 300, t0: int = 0) -> np.ndarray:
    p = est.probabilities
    for i in range(1, n + 1):
        p = est.update(t0 + i * 20 * MS, np.asarray(start) + (goal - np.asarray(start)) * i / n)
    return p


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_registry_builds_every_estimator(name):
    est = make_estimator(name, IntentConfig())
    assert isinstance(est, Estimator)
    est.reset(candidates(), None, 0)
    np.testing.assert_allclose(est.probabilities, 1 / 3)


def test_unknown_estimator_lists_the_valid_names():
    with pytest.raises(ConfigError) as err:
        make_estimator("kalman")
    assert all(name in str(err.value) for name in ESTIMATOR_NAMES)


def test_guider_uses_the_prior_and_the_ablation_does_not():
    prior = np.array([0.2, 0.5, 0.3])
    for name, expected in (("guider", prior), ("guider-uniform", np.full(3, 1 / 3)), ("dragan", np.full(3, 1 / 3))):
        est = make_estimator(name)
        est.reset(candidates(), prior * 10, 0)  # priors are normalised
        np.testing.assert_allclose(est.probabilities, expected)
    est = DraganEstimator(replace(IntentConfig().dragan, use_prior=True))
    est.reset(candidates(), prior, 0)
    np.testing.assert_allclose(est.probabilities, prior)


@pytest.mark.parametrize("weight", [0.0, 0.3, 1.0])
def test_guider_prior_weight_tempers_the_prior(weight):
    """p(t0) is the prior ** prior_weight, renormalised: 0 is the uniform ablation, 1 the prior as given; what
    follows is the same filter (the uniform ablation's trace when the weight is 0)."""
    prior = np.array([0.2, 0.5, 0.3])
    est = GuiderEstimator(replace(IntentConfig().guider, prior_weight=weight))
    est.reset(candidates(), prior, 0)
    np.testing.assert_allclose(est.probabilities, prior**weight / (prior**weight).sum())
    if weight == 0:
        ablation = make_estimator("guider-uniform")
        ablation.reset(candidates(), prior, 0)
        for i, x in enumerate(np.linspace([0.3, 0.0, 0.3], [0.5, 0.1, 0.05], 60)):
            np.testing.assert_allclose(est.update(i * 20_000_000, x), ablation.update(i * 20_000_000, x))


def test_guider_with_a_large_offset_is_dragans_rule():
    """ln(epsilon + d) = ln(epsilon) + d / epsilon + O((d / epsilon)^2): with beta = beta_per_m epsilon, a point goal,
    no lateral scaling, transition, saturation or floor, guider's belief is dragan's along a wandering path."""
    epsilon, beta_per_m = 1000.0, 40.0
    guider = GuiderConfig(
        use_prior=False,
        beta=beta_per_m * epsilon,
        distance_offset_m=epsilon,
        transition_rate_per_s=0.0,
        min_probability=0.0,
        max_evidence_per_m=1e9,
        lateral_scale=1.0,
        grasp_depth_m=0.0,
    )
    intent = replace(IntentConfig(), guider=guider, dragan=replace(IntentConfig().dragan, beta_per_m=beta_per_m))
    ours, theirs = make_estimator("guider", intent), make_estimator("dragan", intent)
    ours.reset(candidates(), None, 0)
    theirs.reset(candidates(), None, 0)
    rng = np.random.default_rng(3)
    path = np.linspace([0.3, 0.1, 0.3], [0.5, 0.0, 0.04], 120) + rng.normal(scale=0.01, size=(120, 3))
    for i, x in enumerate(path):
        p, q = ours.update(i * 20 * MS, x), theirs.update(i * 20 * MS, x)
        np.testing.assert_allclose(np.log(p) - np.log(p).mean(), np.log(q) - np.log(q).mean(), atol=0.01)
    assert np.ptp(np.log(p)) > 0.5  # the path ends on a candidate: not a comparison of two uniform beliefs


@pytest.mark.parametrize(
    "prior, message",
    [
        (np.array([0.5, 0.5]), "2 entries"),
        (np.array([0.5, -0.1, 0.6]), "non-negative"),
        (np.zeros(3), "not all zero"),
        (np.array([np.nan, 1, 1]), "finite"),
    ],
)
def test_bad_priors_are_rejected(prior, message):
    with pytest.raises(ValueError, match=message):
        GuiderEstimator().reset(candidates(), prior, 0)


def test_no_candidates_is_rejected():
    with pytest.raises(ValueError, match="at least one candidate"):
        GuiderEstimator().reset([], None, 0)


def test_single_candidate_is_certain_for_every_estimator():
    for name in ESTIMATOR_NAMES:
        est = make_estimator(name)
        est.reset(candidates(ANCHORS[:1]), None, 0)
        np.testing.assert_array_equal(approach(est, ANCHORS[0]), [1.0])


def test_bad_samples_are_rejected_or_ignored():
    est = GuiderEstimator()
    est.reset(candidates(), None, 0)
    with pytest.raises(ValueError, match="3 coordinates"):
        est.update(MS, np.zeros(2))
    p = approach(est, ANCHORS[1], n=100)
    assert est.update(10**10, np.array([np.nan, 0.0, 0.0])) is p  # not finite: ignored
    assert est.update(10**9, ANCHORS[0]) is p  # older than the last sample: ignored
    assert est.update(2 * 10**9, [0.5, 0.0, 0.03]) is not None  # plain sequences are accepted


def test_returned_beliefs_are_read_only_and_never_change():
    est = GuiderEstimator()
    est.reset(candidates(), None, 0)
    first = est.update(MS, np.array([0.4, 0.0, 0.3]))
    kept = first.copy()
    with pytest.raises(ValueError):
        first[0] = 1.0
    approach(est, ANCHORS[2], t0=MS)
    np.testing.assert_array_equal(first, kept)


def test_motion_gate_smooths_and_cuts_steps():
    gate = MotionGate(MotionConfig(smoothing_s=0.0, min_step_m=0.005, min_speed_mps=0.001))
    gate.reset(0)
    assert gate.push(0, 0.0, 0.0, 0.0) is GateEvent.START
    assert gate.push(10 * MS, 0.004, 0.0, 0.0) is GateEvent.HOLD
    assert gate.push(20 * MS, 0.006, 0.0, 0.0) is GateEvent.STEP
    assert gate.step_length == pytest.approx(0.006) and gate.step.tolist() == pytest.approx([0.006, 0, 0])
    assert gate.push(20 * MS, 0.1, 0.0, 0.0) is GateEvent.HOLD  # same stamp
    assert gate.push(30 * 10**9, 0.012, 0.0, 0.0) is GateEvent.REANCHOR  # 6 mm in 30 s: drift
    assert gate.position.tolist() == pytest.approx([0.012, 0, 0])
    smooth = MotionGate(MotionConfig(smoothing_s=0.1))
    smooth.reset(0)
    smooth.push(0, 0.0, 0.0, 0.0)
    # the low-pass response to a ramp from 0 to 6 mm over one time constant: 6 mm / e = 2.2 mm
    assert smooth.push(100 * MS, 0.006, 0.0, 0.0) is GateEvent.HOLD
    assert smooth.x == pytest.approx(0.006 * np.exp(-1))
    # holding the input: the output follows the constant exponentially
    smooth.push(200 * MS, 0.006, 0.0, 0.0)
    assert smooth.x == pytest.approx(0.006 - 0.006 * (1 - np.exp(-1)) * np.exp(-1))


def test_belief_trace_starts_with_the_prior_and_skips_earlier_samples():
    times = np.arange(-5, 100) * 20 * MS
    path = np.linspace([0.4, 0.0, 0.3], ANCHORS[2], len(times))
    prior = np.array([0.5, 0.3, 0.2])
    trace = belief_trace(GuiderEstimator(), candidates(), prior, 0, times, path)
    assert trace.candidate_ids == (0, 1, 2)
    assert trace.times_ns[0] == 0 and np.all(np.diff(trace.times_ns) > 0) and len(trace.times_ns) == 100
    np.testing.assert_allclose(trace.probabilities[0], prior)
    assert trace.predictions[-1] == 2


FEATURES = {
    "defaults": IntentConfig(),
    "heading, proximity, effort prior, no smoothing": IntentConfig(
        guider=GuiderConfig(
            heading_gain_per_m=30.0,
            proximity_per_m=20.0,
            effort_prior=0.5,
            motion=MotionConfig(smoothing_s=0.0),
        )
    ),
}


@pytest.mark.parametrize("features", FEATURES)
@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_belief_trace_is_update_sample_by_sample(name, features):
    """belief_trace's fast path gives every row exactly as update() does, through pauses, drift, invalid samples and
    stamps that repeat or go back."""
    rng = np.random.default_rng(7)
    n = 400
    times = np.cumsum(rng.integers(5, 40, n)) * MS
    times[[50, 120]] = times[[49, 119]]  # repeated
    times[200] = times[198]  # back in time
    path = np.linspace([0.4, 0.1, 0.3], ANCHORS[1], n) + rng.normal(0, 0.002, (n, 3))
    path[100:160] = path[100] + np.cumsum(rng.normal(0, 2e-5, (60, 3)), axis=0)  # a pause with drift
    path[[30, 31, 250]] = np.nan
    path[260] = [1e7, 0.0, 0.0]
    prior, start = np.array([0.2, 0.5, 0.3]), int(times[3])
    traced = make_estimator(name, FEATURES[features])
    trace = belief_trace(traced, candidates(), prior, start, times[:300], path[:300])
    est = make_estimator(name, FEATURES[features])
    est.reset(candidates(), prior, start)
    rows = [est.probabilities] + [est.update(int(t), x) for t, x in zip(times[:300], path[:300]) if t > start]
    assert np.array_equal(trace.probabilities, np.array(rows))
    assert len(np.unique(trace.probabilities, axis=0)) > 10  # the belief did move
    # the gate ends as it would: updates after the trace go on alike
    for t, x in zip(times[300:], path[300:]):
        assert np.array_equal(traced.update(int(t), x), est.update(int(t), x))
    # a tape cut for one estimator and replayed by another with the same motion setting: the same rows
    tapes: GateTapes = {}
    first = belief_trace(make_estimator("dragan", IntentConfig()), candidates(), prior, start, times, path, tapes)
    again = belief_trace(make_estimator(name, FEATURES[features]), candidates(), prior, start, times, path, tapes)
    alone = belief_trace(make_estimator(name, FEATURES[features]), candidates(), prior, start, times, path)
    assert np.array_equal(again.probabilities, alone.probabilities)
    shared = est.motion == MotionConfig()  # only guider's motion setting differs among FEATURES
    assert len(tapes) == (1 if shared else 2) and first.probabilities.shape[0] == n - 3


def test_belief_trace_refuses_positions_that_are_not_one_3d_point_per_time():
    with pytest.raises(ValueError, match=r"one 3D point per time \(4, 3\), got shape \(4, 2\)"):
        belief_trace(GuiderEstimator(), candidates(), None, 0, np.arange(4) * MS, np.zeros((4, 2)))


def test_guider_floor_keeps_every_candidate_alive():
    cfg = GuiderConfig()
    est = GuiderEstimator(cfg)
    est.reset(candidates(), np.array([1e-9, 1e-9, 1.0]), 0)
    p = approach(est, ANCHORS[2], n=2000)
    assert p.min() >= cfg.min_probability * (1 - 1e-6)
    p = approach(est, ANCHORS[0], start=ANCHORS[2] + [0, 0, 0.1], n=2000, t0=2000 * 20 * MS)
    assert np.argmax(p) == 0  # recovered


def test_guider_transition_is_per_second_and_evidence_per_metre():
    """The same path in 2 s or in 20 s: without transition the same belief; with it the slow walk has forgotten more."""
    finals = {}
    for rate in (0.0, 0.1):
        for n in (100, 1000):  # 50 Hz: 2 s and 20 s
            motion = MotionConfig(smoothing_s=0.0, min_step_m=0.001)  # the last anchor within 1 mm of the end
            est = GuiderEstimator(GuiderConfig(transition_rate_per_s=rate, motion=motion))
            est.reset(candidates(), None, 0)
            finals[rate, n] = approach(est, ANCHORS[1] + [0.01, 0, 0.05], n=n)
    np.testing.assert_allclose(finals[0.0, 100], finals[0.0, 1000], atol=0.005)  # up to the gate's 1 mm resolution
    assert finals[0.1, 1000][1] < finals[0.1, 100][1] < finals[0.0, 100][1]


def test_guider_candidate_axes_fall_back_to_vertical():
    cands = candidates(approach=np.zeros(3))
    a, b = GuiderEstimator(), GuiderEstimator(GuiderConfig(approach_axis=ApproachAxis.CANDIDATE))
    for est in (a, b):
        est.reset(cands, None, 0)
    np.testing.assert_allclose(approach(a, ANCHORS[0]), approach(b, ANCHORS[0]))


def test_guider_lateral_scale_favours_the_candidate_below():
    """A sideways move that stops 10 cm above the middle candidate: with lateral_scale 3 it leads at once
    (isotropically the candidate ahead still leads); after a 6 cm descent it leads either way, more with the scale."""
    leads = []
    above = ANCHORS[1] + [0, 0, 0.1]
    for scale in (1.0, 3.0):
        est = GuiderEstimator(GuiderConfig(lateral_scale=scale, grasp_depth_m=0.0))  # point goals: 10 cm above
        est.reset(candidates(), None, 0)
        hover = approach(est, above, start=(0.5, -0.2, 0.13))
        assert np.argmax(hover) == (2 if scale == 1.0 else 1)
        p = approach(est, above - [0, 0, 0.06], start=above, n=200, t0=10**10)
        assert np.argmax(p) == 1
        leads.append(p[1] - max(p[0], p[2]))
    assert leads[1] > leads[0]


def test_guider_heading_weighs_the_recent_direction():
    """Toward the left, then a turn toward the right candidate: the heading term (forgotten over 2 cm) gives the
    new direction more weight than the progress alone."""
    turn = np.array([0.5, -0.1, 0.15])
    finals = {}
    for kappa, memory in ((0.0, 0.1), (60.0, 0.02)):
        est = GuiderEstimator(GuiderConfig(heading_gain_per_m=kappa, heading_memory_m=memory))
        est.reset(candidates(), None, 0)
        approach(est, turn, start=(0.4, -0.15, 0.3), n=200)
        finals[kappa, memory] = approach(est, ANCHORS[2] + [0, 0, 0.08], start=turn, n=100, t0=10**10)
    assert finals[60.0, 0.02][2] > finals[0.0, 0.1][2]
    assert np.argmax(finals[60.0, 0.02]) == 2


def test_javdani_caps_probabilities():
    for cfg, cap in ((JavdaniConfig(cost_per_m=400.0), 0.99), (JavdaniConfig(max_probability=0.4), 0.4)):
        est = JavdaniEstimator(cfg)
        est.reset(candidates(), None, 0)
        p = approach(est, ANCHORS[1])
        assert np.argmax(p) == 1 and p.max() == pytest.approx(cap) and p.sum() == pytest.approx(1.0)


def test_velocity_angle_ignores_steps_away_from_every_goal():
    est = VelocityAngleEstimator()
    est.reset(candidates(), np.array([0.6, 0.2, 0.2]), 0)
    p = approach(est, np.array([0.2, 0.0, 0.3]), start=(0.4, 0.0, 0.3))  # straight away from all goals
    assert np.argmax(p) in (0, 1, 2) and p.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(p, 1 / 3, atol=0.05)  # only the transition acts: toward uniform


def test_vosa_is_memoryless():
    a, b = VosaEstimator(), VosaEstimator()
    a.reset(candidates(), None, 0)
    b.reset(candidates(), None, 0)
    approach(a, ANCHORS[0] + [0, 0, 0.1], n=100)  # a detour that b never made
    pa = approach(a, ANCHORS[2], start=(0.45, 0.0, 0.2), n=100, t0=10**10)
    pb = approach(b, ANCHORS[2], start=(0.45, 0.0, 0.2), n=100, t0=10**10)
    np.testing.assert_allclose(pa, pb, atol=1e-3)


def test_load_intent_config_from_toml(tmp_path):
    path = tmp_path / "guider.toml"
    path.write_text("""
[topics]
color = "/x"

[intent]
estimators = ["guider", "dragan"]

[intent.guider]
beta = 3
approach_axis = "candidate"
use_prior = false

[intent.guider.motion]
min_step_m = 0.004

[intent.velocity_angle]
switch_probability = 0.1
""")
    cfg = load_intent_config(path)
    assert cfg.estimators == ("guider", "dragan")
    assert cfg.guider.beta == 3.0 and isinstance(cfg.guider.beta, float)
    assert cfg.guider.approach_axis is ApproachAxis.CANDIDATE and cfg.guider.use_prior is False
    assert cfg.guider.motion.min_step_m == 0.004 and cfg.guider.motion.smoothing_s == MotionConfig().smoothing_s
    assert cfg.velocity_angle.switch_probability == 0.1
    assert cfg.dragan == IntentConfig().dragan
    assert load_intent_config(None) == IntentConfig()
    (tmp_path / "empty.toml").write_text("")
    assert load_intent_config(tmp_path / "empty.toml") == IntentConfig()


@pytest.mark.parametrize(
    "section, message",
    [
        ({"estimators": ["guider", "nope"]}, "unknown estimators"),
        ({"estimators": []}, "at least one"),
        ({"kalman": {}}, "unknown settings"),
        ({"guider": {"betta": 1.0}}, "unknown settings"),
        ({"guider": {"beta": -1.0}}, "beta must be > 0"),
        ({"guider": {"beta": "big"}}, "must be a number"),
        ({"guider": {"eta": 0.02}}, "unknown settings"),  # the per-step eta became transition_rate_per_s
        ({"guider": {"transition_rate_per_s": -0.1}}, "transition_rate_per_s"),
        ({"guider": {"min_probability": 0.5}}, "min_probability"),
        ({"guider": {"max_evidence_per_m": 0}}, "max_evidence_per_m"),
        ({"guider": {"lateral_scale": 0.5}}, "lateral_scale"),
        ({"guider": {"heading_gain_per_m": -1.0}}, "heading_gain_per_m"),
        ({"guider": {"heading_memory_m": 0.0}}, "heading_memory_m"),
        ({"guider": {"effort_prior": 1.5}}, "effort_prior"),
        ({"guider": {"proximity_per_m": -1.0}}, "proximity_per_m"),
        ({"guider": {"grasp_depth_m": -0.01}}, "grasp_depth_m"),
        ({"guider": {"prior_weight": 1.5}}, "prior_weight"),
        ({"guider": {"approach_axis": "sideways"}}, "not one of"),
        ({"guider": {"use_prior": 1}}, "true or false"),
        ({"guider": {"motion": {"min_step_m": 0}}}, "min_step_m"),
        ({"javdani": {"max_probability": 1.5}}, "max_probability"),
        ({"vosa": {"temperature": 0.0}}, "temperature"),
        ({"velocity_angle": {"max_angle_deg": 200}}, "max_angle_deg"),
        ({"dragan": 3}, "must be a table"),
    ],
)
def test_invalid_intent_settings_are_config_errors(section, message):
    with pytest.raises(ConfigError, match=message):
        intent_config_from_dict(section)


def test_unreadable_or_invalid_toml_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_intent_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[intent\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_intent_config(bad)
