"""The Panda scene against oracles: Franka's published kinematics, MuJoCo's own collision
detection, and the demonstrator's promises (limits, collision-free, 1 kHz, within 1 cm)."""

from __future__ import annotations

import numpy as np
import pytest

from geoal.data.panda import (
    HOME,
    JOINTS,
    VELOCITY_LIMITS,
    JointScaling,
    Layout,
    PandaScene,
    execute,
    reaching_demos,
    render_frames,
    solve_ik,
)
from geoal.data.retime import Timed, min_jerk, retime, rms_jerk
from geoal.errors import DataError
from geoal.experiments.panda import PandaOracle, check_demonstrations, motion_video
from tests.conftest import THREADS

TARGETS = Layout().targets
WALL_CENTRE = Layout().obstacles[0].centre
CLEAR = HOME + np.array([0.9, 0, 0, 0, 0, 0, 0])
"""The ready pose turned 0.9 rad towards target a: clear of the wall (HOME's hand is in it)."""


@pytest.fixture(scope="module")
def scene():
    return PandaScene()  # loads the MJCF from the installed wheel: no network


@pytest.fixture(scope="module")
def demos(scene):
    return reaching_demos(scene, per_target=5, rate_hz=1000.0, seed=0)


def franka_dh(q: np.ndarray) -> np.ndarray:
    """End-effector position from Franka's published modified DH parameters (a_{i-1}, d_i,
    α_{i-1}) and the TCP 0.2104 m beyond joint 7's frame (flange 0.107 + hand 0.1034)."""
    rows = [(0, 0.333, 0), (0, 0, -np.pi / 2), (0, 0.316, np.pi / 2), (0.0825, 0, np.pi / 2),
            (-0.0825, 0.384, -np.pi / 2), (0, 0, np.pi / 2), (0.088, 0, np.pi / 2)]
    T = np.eye(4)
    for (a, d, al), th in zip(rows, q, strict=True):
        ca, sa, ct, st = np.cos(al), np.sin(al), np.cos(th), np.sin(th)
        T = T @ np.array([[ct, -st, 0, a], [st * ca, ct * ca, -sa, -d * sa],
                          [st * sa, ct * sa, ca, d * ca], [0, 0, 0, 1]])
    return (T @ np.array([0, 0, 0.2104, 1]))[:3]


def test_model_loads_offline_with_named_parts(scene):
    assert [scene.model.joint(n).name for n in JOINTS] == list(JOINTS)
    assert scene.model.geom("wall").id in scene.environment_geoms
    assert len(scene.robot_geoms) > 10 and not scene.robot_geoms & scene.environment_geoms


def test_forward_kinematics_matches_the_published_dh_parameters(scene):
    """The MJCF's joint-6 zero is Franka's − π/2 (module docstring); joint 7 turns about the
    TCP's axis, so it cannot move the position."""
    rng = np.random.default_rng(0)
    for _ in range(25):
        q = rng.uniform(scene.lower, scene.upper)
        dh = q.copy()
        dh[5] += np.pi / 2
        assert np.linalg.norm(scene.ee(q) - franka_dh(dh)) < 1e-3  # MJCF writes 1.57 for π/2
    # Franka's zero pose (all DH angles 0): flange at (0.088, 0, 0.926) pointing down, so the
    # TCP 0.1034 m further down; MJCF joint 6 = −π/2 there
    q = np.zeros(7)
    q[5] = -np.pi / 2
    assert scene.ee(q) == pytest.approx([0.088, 0.0, 0.926 - 0.1034], abs=2e-3)


def test_demonstrations_keep_every_promise(scene, demos):
    assert len(demos) == 2 * 5 and {d.target for d in demos} == set(TARGETS)
    for d in demos:
        assert d.rate_hz == 1000.0 and 1800 <= len(d.q) <= 2201  # 2 s ± 10 % at 1 kHz
        assert (np.abs(np.diff(d.q, axis=0)).max(0) * d.rate_hz < VELOCITY_LIMITS).all()
        assert all(scene.within_limits(q) for q in d.q)
        assert scene.check_path(d.q)["contacts"] == 0  # every configuration, MuJoCo's detector
        assert np.linalg.norm(scene.ee(d.q[-1]) - scene.target(d.target)) < 0.01
    ends = np.stack([d.q[-1] for d in demos if d.target == "a"])
    assert ends.std(0).max() > 1e-3  # natural variation between demonstrations


def test_a_configuration_inside_the_wall_is_flagged(scene):
    q = solve_ik(scene, np.array(WALL_CENTRE), HOME)
    assert np.linalg.norm(scene.ee(q) - WALL_CENTRE) < 0.02
    found = scene.contacts(q)
    assert found and {c.other_geom for c in found} == {"wall"}
    assert scene.check_path(q[None])["penetration"] > 0.01
    assert scene.contacts(CLEAR) == []


def test_naive_interpolation_collides_and_the_transition_does_not(scene, demos):
    """The scene's premise, measured: the straight line in joint space between the two reaching
    end poses goes through the wall; the demonstrated transition goes over it."""
    oracle = PandaOracle(scene, demos)
    naive = np.linspace(oracle.ends[0], oracle.ends[1], 200)
    assert scene.check_path(naive)["contacts"] > 20
    demo = oracle.demonstrate(0, 1, n_frames=2001, seed=0)
    assert demo.states.shape == (2001, 7) and scene.check_path(demo.states)["contacts"] == 0
    assert np.linalg.norm(scene.ee(demo.states[-1]) - scene.target("b")) < 0.01
    assert np.allclose(oracle.scaling.to_q(demo.observations), demo.states, atol=1e-5)


def test_joint_scaling_maps_the_limits_into_the_softplus_range(scene):
    s = JointScaling(scene.lower, scene.upper)
    assert s.to_x(scene.lower) == pytest.approx(np.full(7, 0.1))
    assert s.to_x(scene.upper) == pytest.approx(np.full(7, 0.9))
    q = np.random.default_rng(1).uniform(scene.lower, scene.upper, (50, 7))
    assert np.allclose(s.to_q(s.to_x(q)), q, atol=1e-5)


def test_demonstrations_start_below_the_wall_so_the_short_way_collides(scene, demos):
    """The scene's premise: every reaching demonstration stays below the wall's top on its own
    side, and the straight joint-space line between the two clusters' start poses goes
    through the wall, as does the one between their end poses."""
    top = Layout().obstacles[0].top
    for d in demos:
        ee = scene.ee_path(d.q[::50])
        assert ee[:, 2].max() < top and (np.sign(ee[:, 1]) == np.sign(scene.target(d.target)[1])).all()
    starts = [np.mean([d.q[0] for d in demos if d.target == t], 0) for t in TARGETS]
    assert scene.check_path(np.linspace(*starts, 100))["contacts"] > 20


def test_minimum_jerk_retiming_of_a_line_is_the_closed_form(scene):
    """A straight joint-space line re-timed: q(t) = q0 + Δ σ(t / T) exactly, the limiting joint
    peaks at velocity_fraction × its limit (T is set by it), every joint within its limit, at
    rest at both ends, velocities and accelerations the derivatives of the positions, and the
    RMS jerk the closed form ‖Δ‖ √720 / T³ (∫₀¹ σ‴² = 720)."""
    q0 = HOME.copy()
    delta = np.array([1.5, 0.3, -0.2, 0.8, 0.0, 0.4, 0.1])
    frames = q0 + np.linspace(0, 1, 37)[:, None] * delta
    ref = retime(frames, VELOCITY_LIMITS, 1000.0, min_seconds=0.5, velocity_fraction=0.5)
    T = ref.seconds
    expected_T = 1.875 * np.max(np.abs(delta) / (0.5 * VELOCITY_LIMITS))
    assert expected_T <= T < expected_T + 1e-3
    tau = np.linspace(0, 1, len(ref.q))
    assert np.allclose(ref.q, q0 + min_jerk(tau)[0][:, None] * delta, atol=1e-9)
    assert np.abs(ref.qd).max(0) == pytest.approx(np.abs(delta) * 1.875 / T, rel=1e-4)
    assert (np.abs(ref.qd).max(0) <= 0.5 * VELOCITY_LIMITS + 1e-9).all()
    assert np.abs(ref.qd[[0, -1]]).max() < 1e-12 and np.abs(ref.qdd[[0, -1]]).max() < 1e-9
    assert np.allclose(np.gradient(ref.q, 1e-3, axis=0)[1:-1], ref.qd[1:-1], atol=1e-4)
    assert np.allclose(np.gradient(ref.qd, 1e-3, axis=0)[1:-1], ref.qdd[1:-1], atol=1e-3)
    assert rms_jerk(ref.q, 1000.0) == pytest.approx(np.linalg.norm(delta) * np.sqrt(720) / T**3, rel=1e-2)
    short = retime(frames[[0, -1]], VELOCITY_LIMITS, 1000.0, min_seconds=5.0)
    assert short.seconds == pytest.approx(5.0) and np.allclose(short.q[-1], frames[-1])
    held = retime(np.repeat(q0[None], 5, axis=0), VELOCITY_LIMITS, 1000.0, min_seconds=1.0)
    assert np.allclose(held.q, q0) and held.seconds == pytest.approx(1.0)


def test_execution_in_the_dynamics_follows_a_free_reference(scene, demos):
    """Executed through the actuators with the inverse-dynamics feed-forward, a reaching
    demonstration is followed to within 5 mrad without contact, its jerk within 10 % of the
    reference's; a held pose stays put against gravity (the feed-forward carries it)."""
    assert scene.contacts(CLEAR) == []
    ref = retime(demos[0].q[::10], VELOCITY_LIMITS, 1000.0)
    ex = execute(scene, ref)
    assert ex.contact_steps == 0 and ex.peak_force == 0.0
    assert np.abs(ex.q - ref.q).max() < 5e-3
    assert rms_jerk(ex.q, 1000.0) == pytest.approx(rms_jerk(ref.q, 1000.0), rel=0.1)
    still = execute(scene, Timed(np.repeat(CLEAR[None], 500, 0), np.zeros((500, 7)),
                                 np.zeros((500, 7)), 1000.0))
    assert still.contact_steps == 0 and np.abs(still.q - CLEAR).max() < 1e-4
    with pytest.raises(ValueError, match="500.0 Hz"):
        execute(scene, Timed(ref.q, ref.qd, ref.qdd, 500.0))


def test_executed_motion_is_measured(scene, demos):
    """A demonstration executed: no contact, the end effector on the demonstrations; the naive
    interpolation executed: pressed into the wall (contact steps, a force, a depth) and far
    from them, with a larger jerk (the impact)."""
    oracle = PandaOracle(scene, demos)
    m = oracle.measure(oracle.scaling.to_x(demos[0].q[::10]))
    assert m["contacts"] == 0 and m["penetration"] == 0 and m["tracking_error"] < 5e-3
    assert m["dist_to_demos"] < 0.01 and m["limit_margin"] > 0 and m["duration"] >= 2.0
    ee = scene.ee_path(demos[0].q[::10])
    assert m["path_length"] == pytest.approx(np.linalg.norm(np.diff(ee, axis=0), axis=1).sum(), rel=0.05)
    naive = oracle.measure(oracle.naive(200))
    assert naive["contacts"] > 100 and naive["peak_force"] > 10 and naive["penetration"] > 0
    assert naive["dist_to_demos"] > 0.05 and naive["jerk"] > 10 * m["jerk"]


def test_unreachable_target_or_colliding_demonstration_is_named(scene):
    """A target out of reach, or an obstacle in a reaching demonstration's way, is one line
    naming the target and the reason (before any training)."""
    far = Layout(targets={"a": (1.3, 0.35, 0.12), "b": (0.5, -0.35, 0.12)})
    sc = PandaScene(far)
    demos = reaching_demos(sc, per_target=1, seed=0)
    reach = r"data.targets.a \(1.3, 0.35, 0.12\): out of the demonstrator's reach"
    with pytest.raises(DataError, match=reach):
        check_demonstrations(sc, demos, PandaOracle(sc, demos), 4001)
    from geoal.data.panda import Box

    blocked = Layout(obstacles=(*Layout().obstacles, Box("shelf", (0.5, -0.35, 0.25), (0.1, 0.1, 0.01))))
    sc = PandaScene(blocked)
    demos = reaching_demos(sc, per_target=1, seed=0)
    with pytest.raises(DataError, match=r"data.targets.b .*touches the shelf"):
        check_demonstrations(sc, demos, PandaOracle(sc, demos), 4001)


def test_motion_video_is_an_mp4_of_both_motions(scene, demos):
    if render_frames(scene, HOME[None], n=1) is None:
        pytest.skip("no OpenGL on this machine")
    import imageio.v3 as iio

    q = demos[0].q[::10][:100]  # every 10 ms, 1 s
    data = motion_video(scene, {"one": q, "two": q[: len(q) // 2]}, fps=25)
    frames = iio.imread(data, extension=".mp4")
    assert frames.shape[0] == len(range(0, len(q), 4)) and frames.shape[1:] == (240, 640, 3)
    assert frames[0].std() > 10  # a picture, not a blank


def tiny_panda():
    from geoal.config import ExperimentConfig, ModelConfig, StreamConfig, TrainConfig
    from geoal.experiments.panda import Panda

    return ExperimentConfig(
        name="tiny-panda", torch_threads=THREADS, data=Panda.Data(demos_per_target=5),
        model=ModelConfig(x_dim=7, encoder_hidden=64, decoder="residual", decoder_hidden=32,
                          decoder_layers=2, mean_activation="softplus", n_centres=32),
        train=TrainConfig(lr=1e-3, batch_size=150, warmup_steps=300, rbf_steps=100, warmup_std=0.05,
                          rbf_phase="variance",
                          centre_refresh_every=100, max_retries=0),
        stream=StreamConfig(rounds=1, demo_frames=501, frames=50, geodesic_points=32,
                            geodesic_graph_latents=1000),
    )


@pytest.fixture(scope="module")
def panda_run(prefect_api, tmp_path_factory, sqlite_store):
    from flows.stream import stream_active_learning
    from geoal.tracking import Tracker

    root = tmp_path_factory.mktemp("panda")
    cfg = tiny_panda()
    uri = sqlite_store(root / "store" / "mlflow.db")
    result = stream_active_learning(cfg, uri=uri, outputs=str(root / "out"))
    return cfg, Tracker(cfg.name, uri), result


def test_flow_queries_the_transition_retrains_and_logs_every_round(panda_run):
    cfg, tracker, result = panda_run
    rounds = result.tables["rounds"]
    assert tracker.client.get_run(result.parent_run_id).info.status == "FINISHED"
    assert rounds[0]["n_exceeding"] == 1, "the geodesic did not exceed τ at round 0: no query"
    assert len(rounds) == 2 and rounds[0]["n_demonstrations"] == 1
    assert rounds[1]["n_train"] == rounds[0]["n_train"] + cfg.stream.demo_frames
    figures = ("contacts", "penetration", "peak_force", "tracking_error", "limit_margin", "jerk",
               "duration", "path_length", "dist_to_demos")
    keys = ([f"{m}_A1A2" for m in ("max_mf_over_tau", *figures)]
            + [f"naive_{m}" for m in figures] + ["n_demonstrations", "tau"])
    for key in keys:
        assert [s for s, _ in tracker.metric_history(result.parent_run_id, key)] == [0, 1], key
    naive = tracker.metric_history(result.parent_run_id, "naive_contacts")
    assert all(v > 0 for _, v in naive)  # the baseline goes through the wall, every round
    folder = tracker.artifact_dir(result.parent_run_id)
    for name in ("round-0/latent_mf.png", "round-1/latent_mf.png", "ee_paths.png"):
        assert (folder / name).read_bytes().startswith(b"\x89PNG"), name
    if render_frames(PandaScene(), HOME[None], n=1) is not None:  # OpenGL here: frames expected
        assert (folder / "frames.png").read_bytes().startswith(b"\x89PNG")
        assert (folder / "motion.mp4").read_bytes()[4:8] == b"ftyp"  # an MP4 container


@pytest.mark.slow
def test_panda_quick_is_the_papers_before_and_after(tmp_path):
    """configs/panda-quick.yaml, seed 0, the whole loop (≈ 2 min; docs/reports/panda.md):
    round 0's executed geodesic is flagged by the config's rule and presses into the wall; the
    last round's is not (the loop stopped by itself), touches nothing, jerks less and runs
    closer to the demonstrations; the naive interpolation collides in every round."""
    from pathlib import Path

    from geoal.config_loader import load_config
    from geoal.experiments import experiment
    from geoal.store import RunStore
    from geoal.stream import run_stream

    cfg = load_config(Path(__file__).parents[1] / "configs" / "panda-quick.yaml")
    exp = experiment(cfg)
    exp.check()
    rounds = run_stream(cfg, exp.initial_data(), exp.oracle, RunStore(tmp_path), cfg.seed,
                        round_metrics=exp.round_metrics)
    before, after = rounds[0].trajectories[0], rounds[-1].trajectories[0]
    assert before.exceeds and before.metrics["contacts"] > 0
    assert not any(t.exceeds for t in rounds[-1].trajectories) and len(rounds) <= cfg.stream.rounds + 1
    assert after.metrics["contacts"] == 0 and after.metrics["limit_margin"] > 0
    assert after.metrics["jerk"] < before.metrics["jerk"]
    assert after.metrics["dist_to_demos"] < before.metrics["dist_to_demos"]
    assert all(r.extra["naive_contacts"] > 0 for r in rounds)
