"""Properties every estimator keeps under arbitrary motion, and the behaviours guider must have.

Moving straight at a candidate makes it the top candidate on arrival for every estimator;
dragan and javdani (path-length costs) even raise it at every step. guider does not
promise every step: its log-distance progress can favour a nearer neighbour for a
while, and its transition pulls toward uniform. Exceptions, from the published rules:
* velocity-angle scores only the direction of motion, so a candidate right behind the
  target on the same line gets the same likelihood: straight approach makes the target
  *a* top candidate (ties allowed), not *the* top candidate;
* vosa is memoryless and compares confidences near 1 m scale, so only the final
  approach (where the direction term of the target is maximal) makes it top.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from guider_viz.intent import ESTIMATOR_NAMES, make_estimator
from guider_viz.types import Candidate, CandidateKind

PERIOD_NS = 20_000_000  # 50 Hz
SPACING_M = 0.04
FEW = settings(max_examples=25, deadline=None)


def candidates(anchors: np.ndarray) -> list[Candidate]:
    n = len(anchors)
    return [
        Candidate(
            k,
            CandidateKind.GRASP_REGION,
            100 + k,
            np.zeros((1, 1), bool),
            np.zeros((1, 3)),
            np.asarray(a, dtype=float),
            np.array([0.0, 0.0, -1.0]),
            0.04,
            1.0 / n,
        )
        for k, a in enumerate(anchors)
    ]


@st.composite
def scenes(draw, min_n: int = 2, max_n: int = 6) -> np.ndarray:
    """Grasp centres on a table patch, on a 4 cm grid with +-4 mm jitter (so >= 3.2 cm apart)."""
    n = draw(st.integers(min_n, max_n))
    cells = draw(st.lists(st.tuples(st.integers(0, 7), st.integers(0, 7)), min_size=n, max_size=n, unique=True))
    jitter = draw(st.lists(st.tuples(*[st.floats(-0.004, 0.004)] * 2, st.floats(0.0, 0.06)), min_size=n, max_size=n))
    return np.array(
        [
            [0.35 + SPACING_M * i + jx, -0.15 + SPACING_M * j + jy, 0.02 + z]
            for (i, j), (jx, jy, z) in zip(cells, jitter)
        ]
    )


def priors(n: int):
    return st.one_of(st.none(), st.lists(st.floats(0.01, 1.0), min_size=n, max_size=n).map(np.array))


def line(a: np.ndarray, b: np.ndarray, speed_mps: float) -> list[np.ndarray]:
    """Samples at 50 Hz from a (excluded) to b (included) at constant speed."""
    n = max(int(np.ceil(np.linalg.norm(b - a) / (speed_mps * PERIOD_NS * 1e-9))), 1)
    return [a + (b - a) * (i / n) for i in range(1, n + 1)]


def feed(estimator, path: list[np.ndarray], t0: int = 0) -> tuple[int, np.ndarray]:
    """Feed ``path`` at 50 Hz after ``t0``; return the last time and probabilities."""
    t, p = t0, estimator.probabilities
    for x in path:
        t += PERIOD_NS
        p = estimator.update(t, x)
    return t, p


def hold(x: np.ndarray, seconds: float) -> list[np.ndarray]:
    return [x.copy() for _ in range(int(seconds * 1e9 / PERIOD_NS))]


def assert_distribution(p: np.ndarray, n: int) -> None:
    assert p.shape == (n,)
    assert np.all(np.isfinite(p)) and np.all(p >= 0)
    assert p.sum() == pytest.approx(1.0, abs=1e-9)


coordinates = st.floats(-2.0, 2.0, allow_nan=False)
moves = st.lists(
    st.tuples(st.integers(1, 300_000_000), st.tuples(coordinates, coordinates, coordinates), st.booleans()),
    min_size=1,
    max_size=80,
)


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
@FEW
@given(data=st.data(), anchors=scenes(1, 6), motion=moves)
def test_probabilities_stay_a_distribution(name, data, anchors, motion):
    est = make_estimator(name)
    est.reset(candidates(anchors), data.draw(priors(len(anchors))), 0)
    assert_distribution(est.probabilities, len(anchors))
    t, x = 0, np.array([0.5, 0.0, 0.3])
    for dt, target, jump in motion:
        t += dt
        # either jump anywhere or take a small step toward the drawn point
        x = np.array(target) if jump else x + 0.01 * (np.array(target) - x)
        p = est.update(t, x)
        assert_distribution(p, len(anchors))
        assert not p.flags.writeable


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
@FEW
@given(
    anchors=scenes(2, 6),
    k=st.integers(0, 5),
    start=st.tuples(st.floats(0.25, 0.75), st.floats(-0.3, 0.3), st.floats(0.25, 0.4)),
)
def test_moving_straight_at_a_candidate_makes_it_top(name, anchors, k, start):
    k %= len(anchors)
    est = make_estimator(name)
    est.reset(candidates(anchors), None, 0)
    before = est.probabilities[k]
    _, p = feed(est, line(np.array(start), anchors[k], 0.05) + hold(anchors[k], 1.0))
    if name == "velocity-angle":
        assert p[k] >= p.max() - 1e-9
    else:
        assert int(np.argmax(p)) == k
        assert p[k] > before


@pytest.mark.parametrize("name", ["dragan", "javdani"])
@FEW
@given(
    anchors=scenes(2, 6),
    k=st.integers(0, 5),
    data=st.data(),
    start=st.tuples(st.floats(0.25, 0.75), st.floats(-0.3, 0.3), st.floats(0.25, 0.4)),
)
def test_path_length_rules_raise_the_goal_at_every_step(name, anchors, k, data, start):
    """With path length as cost, a step straight at g is optimal for g only, so p_g never drops (cap included)."""
    k %= len(anchors)
    est = make_estimator(name)
    est.reset(candidates(anchors), data.draw(priors(len(anchors))), 0)
    t, previous = 0, est.probabilities[k]
    for x in line(np.array(start), anchors[k], 0.05) + hold(anchors[k], 1.0):
        t += PERIOD_NS
        p = est.update(t, x)[k]
        assert p >= previous - 1e-12
        previous = p


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
@FEW
@given(
    anchors=scenes(2, 6),
    data=st.data(),
    waypoint=st.tuples(st.floats(0.3, 0.7), st.floats(-0.2, 0.2), st.floats(0.1, 0.4)),
)
def test_holding_still_changes_nothing(name, anchors, data, waypoint):
    est = make_estimator(name)
    est.reset(candidates(anchors), data.draw(priors(len(anchors))), 0)
    start = np.array([0.5, 0.0, 0.3])
    t, p0 = feed(est, hold(start, 3.0))
    if name != "vosa":  # vosa is memoryless: its first sample replaces the prior by confidences
        np.testing.assert_array_equal(p0, est.probabilities)
    t, _ = feed(est, line(start, np.array(waypoint), 0.04) + hold(np.array(waypoint), 1.0), t)
    settled = est.probabilities
    _, p = feed(est, hold(np.array(waypoint), 20.0), t)
    np.testing.assert_array_equal(p, settled)


@FEW
@given(anchors=scenes(2, 6), data=st.data(), seed=st.integers(0, 2**32 - 1))
def test_guider_ignores_millimetre_noise_at_standstill(anchors, data, seed):
    rng = np.random.default_rng(seed)
    est = make_estimator("guider")
    est.reset(candidates(anchors), data.draw(priors(len(anchors))), 0)
    prior = est.probabilities.copy()
    rest = np.array([0.5, 0.05, 0.3])
    _, p = feed(est, [rest + rng.uniform(-0.001, 0.001, 3) for _ in range(1500)])  # 30 s of +-1 mm
    np.testing.assert_array_equal(p, prior)
    # after moving and stopping, the anchor may sit a few mm from the rest point: at most one small step
    target = anchors[0] + np.array([0.0, 0.0, 0.1])
    t, _ = feed(est, line(rest, target, 0.04) + hold(target, 1.0), 30 * 10**9)
    settled = est.probabilities.copy()
    _, p = feed(est, [target + rng.uniform(-0.001, 0.001, 3) for _ in range(1500)], t)
    cfg = est.config  # that one step spreads at most max_transition_gap_s of transition, plus its small evidence
    assert np.max(np.abs(p - settled)) < 1 - np.exp(-cfg.transition_rate_per_s * cfg.max_transition_gap_s) + 0.02


@FEW
@given(anchors=scenes(2, 6), k=st.integers(0, 5), offset=st.integers(0, 4), fraction=st.floats(0.5, 0.9))
def test_guider_recovers_after_a_detour(anchors, k, offset, fraction):
    """Toward a distractor (favoured by the prior), a pause, then straight at the target: the target wins."""
    n = len(anchors)
    k = k % n
    j = (k + 1 + offset % (n - 1)) % n
    prior = np.full(n, 0.5 / (n - 1))
    prior[j] = 0.5
    est = make_estimator("guider")
    est.reset(candidates(anchors), prior, 0)
    start = np.array([0.45, 0.0, 0.35])
    aside = start + fraction * (anchors[j] + np.array([0.0, 0.0, 0.1]) - start)
    path = line(start, aside, 0.05) + hold(aside, 3.0) + line(aside, anchors[k] + np.array([0.0, 0.0, 0.1]), 0.05)
    path += line(path[-1], anchors[k], 0.01) + hold(anchors[k], 1.0)
    _, p = feed(est, path)
    assert int(np.argmax(p)) == k


@FEW
@given(
    n=st.integers(2, 4),
    k=st.integers(0, 3),
    wrong=st.integers(0, 3),
    y0=st.floats(-0.1, 0.1),
    error=st.tuples(st.floats(-0.012, 0.012), st.floats(-0.012, 0.012)),
    speed=st.floats(0.003, 0.012),
)
def test_guider_separates_candidates_4cm_apart_on_the_final_approach(n, k, wrong, y0, error, speed):
    """Align 10 cm above the target with a 1 cm error, correct it slowly, descend: the target ends on top."""
    k, wrong = k % n, wrong % n
    anchors = np.array([[0.5, y0 + 0.04 * i, 0.03] for i in range(n)])
    prior = np.full(n, 1.0 / n)
    if wrong != k:  # perception favours a neighbour
        prior = np.full(n, 0.5 / (n - 1))
        prior[wrong] = 0.5
    est = make_estimator("guider")
    est.reset(candidates(anchors), prior, 0)
    above = anchors[k] + np.array([error[0], error[1], 0.1])
    start = np.array([0.42, 0.0, 0.33])
    path = line(start, above, 0.04) + hold(above, 1.0)
    path += line(above, anchors[k] + np.array([0.0, 0.0, 0.1]), speed)  # slow lateral alignment
    path += line(path[-1], anchors[k], speed) + hold(anchors[k], 0.5)  # slow vertical descent
    _, p = feed(est, path)
    assert int(np.argmax(p)) == k
    assert p[k] > 0.5


# --- scale invariance of guider's evidence (issue 11) -------------------------------------------------------------


def walk(vertices: np.ndarray, seconds: float, rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The polyline ``vertices`` walked at constant speed in ``seconds``, sampled at ``rate_hz`` plus at every vertex.

    Returns the sample times (ns, from 1 ns after 0), positions, and the sample index of each vertex after the first.
    """
    lengths = np.linalg.norm(np.diff(vertices, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(lengths)])
    vertex_t = arc / arc[-1] * seconds
    t = np.union1d(np.arange(1, int(seconds * rate_hz) + 1) / rate_hz, vertex_t[1:])
    positions = np.column_stack([np.interp(t, vertex_t, vertices[:, i]) for i in range(3)])
    return (t * 1e9).round().astype(np.int64), positions, np.searchsorted(t, vertex_t[1:])


def beliefs_at_vertices(config, anchors, prior, vertices, seconds, rate_hz) -> np.ndarray:
    from guider_viz.intent import GuiderEstimator

    est = GuiderEstimator(config)
    est.reset(candidates(anchors), prior, 0)
    est.update(0, vertices[0])
    times, positions, at_vertex = walk(vertices, seconds, rate_hz)
    rows = [est.update(int(t), x) for t, x in zip(times, positions)]
    return np.array([rows[i] for i in at_vertex])


def log_odds(p: np.ndarray) -> np.ndarray:
    return np.log(p) - np.log(p).mean(axis=-1, keepdims=True)


paths = (
    st.integers(2, 5)
    .flatmap(
        lambda n: st.lists(
            st.tuples(st.floats(0.25, 0.75), st.floats(-0.25, 0.25), st.floats(0.05, 0.4)),
            min_size=n + 1,
            max_size=n + 1,
        )
    )
    .filter(lambda v: np.all(np.linalg.norm(np.diff(np.array(v), axis=0), axis=1) > 0.02))
)  # segments of at least 2 cm


def fine_gate(**guider):
    """guider with a 0.1 mm gate: every sample here is scored, so the belief at a vertex is the belief of the vertex
    (with the default 5 mm gate the anchor may lag up to 5 mm behind it, which near a candidate is visible)."""
    from guider_viz.intent import GuiderConfig, MotionConfig

    motion = MotionConfig(smoothing_s=guider.pop("smoothing_s", 0.1), min_step_m=0.0001, min_speed_mps=0.0)
    return GuiderConfig(motion=motion, **guider)


@FEW
@given(
    anchors=scenes(2, 6),
    data=st.data(),
    vertices=paths,
    seconds=st.floats(1.0, 10.0),
    rates=st.tuples(st.floats(20.0, 30.0), st.floats(90.0, 110.0)),
)
def test_guider_belief_does_not_depend_on_the_sample_rate(anchors, data, vertices, seconds, rates):
    """The same path in the same time at 20-30 Hz and at 90-110 Hz: the same belief at every vertex
    (transition and smoothing on, their defaults), up to the resolution of the gate."""
    vertices = np.array(vertices)
    prior = data.draw(priors(len(anchors)))
    coarse, fine = (beliefs_at_vertices(fine_gate(), anchors, prior, vertices, seconds, r) for r in rates)
    np.testing.assert_allclose(log_odds(coarse), log_odds(fine), atol=0.25)
    np.testing.assert_allclose(coarse, fine, atol=0.03)


@FEW
@given(
    anchors=scenes(2, 6),
    data=st.data(),
    vertices=paths,
    durations=st.tuples(st.floats(1.0, 3.0), st.floats(10.0, 30.0)),
    rates=st.tuples(st.floats(20.0, 100.0), st.floats(20.0, 30.0)),
)
def test_guider_evidence_does_not_depend_on_speed_or_rate(anchors, data, vertices, durations, rates):
    """The same path walked in 1-3 s and in 10-30 s, each at its own rate: without the (per-second) transition
    and the (time-domain) smoothing, the same belief at every vertex."""
    vertices = np.array(vertices)
    prior = data.draw(priors(len(anchors)))
    config = fine_gate(transition_rate_per_s=0.0, smoothing_s=0.0)
    fast, slow = (beliefs_at_vertices(config, anchors, prior, vertices, s, r) for s, r in zip(durations, rates))
    np.testing.assert_allclose(log_odds(fast), log_odds(slow), atol=0.25)
    np.testing.assert_allclose(fast, slow, atol=0.03)


@FEW
@given(anchors=scenes(2, 6), vertices=paths, rates=st.tuples(st.floats(20.0, 30.0), st.floats(90.0, 110.0)))
def test_guider_transition_is_a_rate_per_second(anchors, vertices, rates):
    """Transition only (no evidence: beta tiny): the belief after a walk depends on its duration, not on its samples."""
    vertices = np.array(vertices)
    prior = np.linspace(1.0, 2.0, len(anchors))
    config = fine_gate(beta=1e-9, transition_rate_per_s=0.5, smoothing_s=0.0)
    coarse, fine = (beliefs_at_vertices(config, anchors, prior, vertices, 3.0, r) for r in rates)
    np.testing.assert_allclose(coarse, fine, atol=0.01)
    spread = 1 - np.exp(-0.5 * 3.0)  # the whole walk's mixing weight, up to the last unscored mm
    expected = (1 - spread) * prior / prior.sum() + spread / len(prior)
    np.testing.assert_allclose(coarse[-1], expected, atol=0.02)


# --- guider's heading evidence: kappa (cos theta - 1) per metre, forgotten over heading_memory_m ------------------


@settings(max_examples=10, deadline=None)
@given(
    anchors=scenes(2, 6),
    data=st.data(),
    vertices=paths,
    durations=st.tuples(st.floats(1.0, 3.0), st.floats(10.0, 30.0)),
    rates=st.tuples(st.floats(20.0, 100.0), st.floats(20.0, 30.0)),
    kappa=st.floats(5.0, 100.0),
    memory=st.floats(0.02, 0.5),
)
def test_guider_heading_evidence_does_not_depend_on_speed_or_rate(
    anchors, data, vertices, durations, rates, kappa, memory
):
    """The heading term is accumulated and forgotten per metre: the same path fast or slow, densely or sparsely
    sampled, gives the same belief at every vertex."""
    vertices = np.array(vertices)
    prior = data.draw(priors(len(anchors)))
    config = fine_gate(transition_rate_per_s=0.0, smoothing_s=0.0, heading_gain_per_m=kappa, heading_memory_m=memory)
    fast, slow = (beliefs_at_vertices(config, anchors, prior, vertices, s, r) for s, r in zip(durations, rates))
    np.testing.assert_allclose(log_odds(fast), log_odds(slow), atol=0.25)
    np.testing.assert_allclose(fast, slow, atol=0.03)


@FEW
@given(anchors=scenes(2, 6), vertices=paths, kappa=st.floats(5.0, 60.0))
def test_guider_heading_never_forgotten_is_dragan(anchors, vertices, kappa):
    """Integrated over the path, kappa (cos theta_k - 1) ds is kappa (d_k(start) - d_k(now) - path length): with no
    forgetting the heading term telescopes to Dragan's rule with beta_per_m = kappa (why it is forgotten)."""
    from guider_viz.intent import DraganConfig, IntentConfig

    vertices = np.array(vertices)
    config = fine_gate(
        beta=1e-9, transition_rate_per_s=0.0, smoothing_s=0.0, min_probability=0.0, heading_gain_per_m=kappa
    )  # never forgotten, the pieces' evidence telescopes exactly: any gate will do (5 mm is cheaper)
    config = replace(config, heading_memory_m=float("inf"), motion=replace(config.motion, min_step_m=0.005))
    heading = beliefs_at_vertices(config, anchors, None, vertices, 3.0, 50.0)
    dragan = make_estimator("dragan", IntentConfig(dragan=DraganConfig(beta_per_m=kappa, motion=config.motion)))
    dragan.reset(candidates(anchors), None, 0)
    dragan.update(0, vertices[0])
    times, positions, at_vertex = walk(vertices, 3.0, 50.0)
    rows = [dragan.update(int(t), x) for t, x in zip(times, positions)]
    np.testing.assert_allclose(heading, np.array([rows[i] for i in at_vertex]), atol=1e-6)


@FEW
@given(anchors=scenes(2, 6), vertices=paths, memory=st.floats(0.005, 0.02))
def test_guider_heading_forgets_what_came_before(anchors, vertices, memory):
    """Heading only (no progress, no transition): after the last segment (>= 2 cm, >= one memory) the belief is the
    one of that segment alone, up to exp(-its length / memory) of what came before."""
    vertices = np.array(vertices)
    config = fine_gate(
        beta=1e-9, transition_rate_per_s=0.0, smoothing_s=0.0, heading_gain_per_m=20.0, heading_memory_m=memory
    )
    config = replace(config, motion=replace(config.motion, min_step_m=0.001))  # pieces well within one memory
    whole = beliefs_at_vertices(config, anchors, None, vertices, 3.0, 50.0)[-1]
    last = beliefs_at_vertices(config, anchors, None, vertices[-2:], 1.0, 50.0)[-1]
    np.testing.assert_allclose(log_odds(whole), log_odds(last), atol=4 * 20.0 * memory * np.exp(-0.02 / memory) + 1e-3)


# --- guider's effort prior: p(t0) exp(-effort beta V_k(x_s)), nearer goals likelier from where the step starts ------


@settings(max_examples=10, deadline=None)
@given(
    anchors=scenes(2, 6),
    data=st.data(),
    vertices=paths,
    durations=st.tuples(st.floats(1.0, 3.0), st.floats(10.0, 30.0)),
    rates=st.tuples(st.floats(20.0, 100.0), st.floats(20.0, 30.0)),
    effort=st.floats(0.05, 1.0),
)
def test_guider_effort_prior_does_not_depend_on_speed_or_rate(anchors, data, vertices, durations, rates, effort):
    """The effort prior depends on the step's first position only: the same path fast or slow, densely or sparsely
    sampled, still gives the same belief at every vertex."""
    vertices = np.array(vertices)
    prior = data.draw(priors(len(anchors)))
    config = fine_gate(transition_rate_per_s=0.0, smoothing_s=0.0, effort_prior=effort)
    fast, slow = (beliefs_at_vertices(config, anchors, prior, vertices, s, r) for s, r in zip(durations, rates))
    np.testing.assert_allclose(log_odds(fast), log_odds(slow), atol=0.25)
    np.testing.assert_allclose(fast, slow, atol=0.03)


@FEW
@given(anchors=scenes(2, 6), data=st.data(), vertices=paths, beta=st.floats(0.5, 8.0))
def test_guider_full_effort_prior_weighs_the_present_position_only(anchors, data, vertices, beta):
    """With effort_prior = 1 (and no transition, saturation or floor) the start's term of the telescoped evidence
    cancels: the belief is p(t0) exp(-beta V_k(x)) at the present x, whatever the path before (memoryless, as
    vosa's proximity term, but in the filter's potential)."""
    from guider_viz.intent.guider import approach_axes, features, potential_coefficients

    vertices = np.array(vertices)
    prior = data.draw(priors(len(anchors)))
    config = fine_gate(
        beta=beta, transition_rate_per_s=0.0, smoothing_s=0.0, min_probability=0.0, max_evidence_per_m=1e6
    )
    config = replace(config, effort_prior=1.0, grasp_depth_m=0.0)  # the plain quadratic form below
    beliefs = beliefs_at_vertices(config, anchors, prior, vertices, 3.0, 50.0)
    cands = candidates(anchors)
    coef = potential_coefficients(anchors, approach_axes(cands, config.approach_axis), config.lateral_scale)
    p0 = np.ones(len(anchors)) if prior is None else np.asarray(prior)
    for x, p in zip(vertices[1:], beliefs):
        d = np.sqrt(coef @ features(*x))
        expected = p0 / p0.sum() * (config.distance_offset_m + d) ** -beta  # exp(-beta V)
        # the anchor lags the vertex by < min_step_m, up to lateral_scale times that in the filter's metric: each
        # beta V_k is off by at most beta ln((epsilon + d_k) / (epsilon + d_k - lag)), centred log-odds by twice that
        lag = config.lateral_scale * config.motion.min_step_m
        eps = config.distance_offset_m
        bound = 2 * beta * np.max(np.log((eps + d) / (eps + np.maximum(d - lag, 0.0))))
        np.testing.assert_allclose(log_odds(p), log_odds(expected / expected.sum()), atol=bound + 1e-9)


@FEW
@given(
    x=st.floats(0.3, 0.6),
    y=st.floats(-0.2, 0.2),
    gap=st.floats(0.03, 0.2),
    lower=st.floats(0.0, 0.15),
    depth=st.floats(0.01, 0.045),
    data=st.data(),
)
def test_guider_descending_into_the_grasp_raises_the_target(x, y, gap, lower, depth, data):
    """The grasp reaches ``grasp_depth_m`` past c_k along the approach (down): two candidates side by side, the
    second up to 15 cm lower; the hand above the first descends onto it and on into the grasp. Past c_k the descent
    is still progress toward the first (not toward the lower one, as with the segment past c_k free), and with a
    point goal (no depth) it would count against it."""
    anchors = np.array([[x, y, 0.2], [x, y + gap, 0.2 - lower]])
    prior = data.draw(priors(2))
    descent = np.array([[x, y, 0.3], [x, y, 0.2], [x, y, 0.2 - depth / 2], [x, y, 0.2 - 0.95 * depth]])
    config = fine_gate(transition_rate_per_s=0.0, smoothing_s=0.0, min_probability=0.0, grasp_depth_m=depth)
    at_c, half, deep = log_odds(beliefs_at_vertices(config, anchors, prior, descent, 3.0, 50.0))
    assert at_c[0] < half[0] < deep[0]  # every centimetre into the grasp counts for the target
    assert deep[0] > 0  # the top candidate
    at_c, _, deep = log_odds(
        beliefs_at_vertices(replace(config, grasp_depth_m=0.0), anchors, prior, descent, 3.0, 50.0)
    )
    assert deep[0] < at_c[0] - 0.1  # the point-goal potential: going past c_k counts against it


# --- guider's proximity term: the output belief times exp(-lambda d_k(x)) at the present position --------------------


@settings(max_examples=10, deadline=None)
@given(
    anchors=scenes(2, 6),
    data=st.data(),
    vertices=paths,
    durations=st.tuples(st.floats(1.0, 3.0), st.floats(10.0, 30.0)),
    rates=st.tuples(st.floats(20.0, 100.0), st.floats(20.0, 30.0)),
    proximity=st.floats(1.0, 300.0),
    effort=st.sampled_from([0.0, 0.5]),
)
def test_guider_proximity_does_not_depend_on_speed_or_rate(
    anchors, data, vertices, durations, rates, proximity, effort
):
    """The proximity term depends on the present position only: the same path fast or slow, densely or sparsely
    sampled, still gives the same belief at every vertex."""
    vertices = np.array(vertices)
    prior = data.draw(priors(len(anchors)))
    config = fine_gate(transition_rate_per_s=0.0, smoothing_s=0.0, proximity_per_m=proximity, effort_prior=effort)
    fast, slow = (beliefs_at_vertices(config, anchors, prior, vertices, s, r) for s, r in zip(durations, rates))
    np.testing.assert_allclose(log_odds(fast), log_odds(slow), atol=0.25)
    np.testing.assert_allclose(fast, slow, atol=0.03)


@FEW
@given(
    anchors=scenes(2, 6),
    data=st.data(),
    vertices=paths,
    proximity=st.floats(1.0, 100.0),
    lateral=st.floats(1.0, 5.0),
    depth=st.sampled_from([0.0, 0.045]),
)
def test_guider_proximity_weighs_the_present_position_only(anchors, data, vertices, proximity, lateral, depth):
    """Proximity only (no progress evidence: beta tiny; no transition, no floor): at every vertex the belief is
    p(t0) exp(-lambda ||M_k (x - g_k)||), the lateral offset scaled, to the grasp's bottom g_k and free below it
    (a point goal c_k where grasp_depth_m = 0), whatever the path before (not accumulated)."""
    vertices = np.array(vertices)
    prior = data.draw(priors(len(anchors)))
    config = fine_gate(
        beta=1e-9, transition_rate_per_s=0.0, smoothing_s=0.0, min_probability=0.0, proximity_per_m=proximity
    )
    config = replace(config, lateral_scale=lateral, grasp_depth_m=depth)
    beliefs = beliefs_at_vertices(config, anchors, prior, vertices, 3.0, 50.0)
    p0 = np.ones(len(anchors)) if prior is None else np.asarray(prior)
    for x, p in zip(vertices[1:], beliefs):
        offset = x - anchors
        along = np.minimum(anchors[:, 2] - depth - x[2], 0.0)  # along the (down) approach, to the grasp's bottom
        if depth == 0:  # a point goal (see guider.py): below c_k counts too
            along = offset[:, 2]
        distance = np.sqrt(lateral**2 * (offset[:, 0] ** 2 + offset[:, 1] ** 2) + along**2)
        expected = p0 / p0.sum() * np.exp(-proximity * distance)
        np.testing.assert_allclose(
            log_odds(p), log_odds(expected / expected.sum()), atol=3e-4 * proximity * lateral + 1e-6
        )  # the gate lags <= 0.1 mm: <= lambda lateral 1e-4 nats per candidate
