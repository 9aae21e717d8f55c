"""The Panda scene against oracles: Franka's published kinematics, MuJoCo's own collision
detection, and the demonstrator's promises (limits, collision-free, 1 kHz, within 1 cm)."""

from __future__ import annotations

import numpy as np
import pytest

from geoal.data.panda import (
    HOME,
    JOINTS,
    TARGETS,
    WALL_CENTRE,
    JointScaling,
    PandaScene,
    reaching_demos,
    solve_ik,
)
from geoal.experiments.panda import PandaOracle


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
        assert d.rate_hz == 1000.0 and 1300 < len(d.q) < 1700  # 1.5 s ± 10 % at 1 kHz
        assert np.abs(np.diff(d.q, axis=0)).max() < 0.01  # ≤ 10 rad/s between 1 ms samples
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
    assert scene.contacts(HOME) == []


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


def test_playback_measures_a_known_path(scene, demos):
    """A demonstration played back: no contact, the path length of its end-effector polyline,
    distance to the demonstrations ≈ 0 (it is one), and a straight line has zero jerk."""
    oracle = PandaOracle(scene, demos)
    d = demos[0].q[::10]
    m = oracle.measure(oracle.scaling.to_x(d))
    ee = scene.ee_path(d)
    assert m["contacts"] == 0 and m["penetration"] == 0
    assert m["path_length"] == pytest.approx(np.linalg.norm(np.diff(ee, axis=0), axis=1).sum())
    assert m["dist_to_demos"] < 0.01
    line = np.linspace(oracle.ends[0], oracle.ends[0] + 0.01, 50)
    smooth = oracle.measure(oracle.scaling.to_x(line))["jerk"]  # float32 rounding only
    jumpy = line.copy()
    jumpy[25:] += 0.05  # a 0.05 rad jump in one frame
    assert smooth < 0.05 < 100 * smooth < oracle.measure(oracle.scaling.to_x(jumpy))["jerk"]


def tiny_panda():
    from geoal.config import ExperimentConfig, ModelConfig, StreamConfig, TrainConfig
    from geoal.experiments.panda import Panda

    return ExperimentConfig(
        name="tiny-panda", torch_threads=2, data=Panda.Data(demos_per_target=5),
        model=ModelConfig(x_dim=7, encoder_hidden=64, decoder="residual", decoder_hidden=32,
                          decoder_layers=2, mean_activation="softplus", n_centres=32),
        train=TrainConfig(lr=1e-3, batch_size=150, warmup_steps=300, rbf_steps=100,
                          centre_refresh_every=100, max_retries=0),
        stream=StreamConfig(rounds=1, demo_frames=501, frames=50, geodesic_points=32,
                            geodesic_graph_latents=1000),
    )


@pytest.fixture(scope="module")
def panda_run(prefect_api, tmp_path_factory):
    from flows.stream import stream_active_learning
    from geoal.tracking import Tracker

    root = tmp_path_factory.mktemp("panda")
    cfg = tiny_panda()
    uri = f"sqlite:///{root / 'store' / 'mlflow.db'}"
    result = stream_active_learning(cfg, uri=uri, outputs=str(root / "out"))
    return cfg, Tracker(cfg.name, uri), result


def test_flow_queries_the_transition_retrains_and_logs_every_round(panda_run):
    cfg, tracker, result = panda_run
    rounds = result.tables["rounds"]
    assert tracker.client.get_run(result.parent_run_id).info.status == "FINISHED"
    assert rounds[0]["n_exceeding"] == 1, "the geodesic did not exceed τ at round 0: no query"
    assert len(rounds) == 2 and rounds[0]["n_demonstrations"] == 1
    assert rounds[1]["n_train"] == rounds[0]["n_train"] + cfg.stream.demo_frames
    keys = [f"{m}_A1A2" for m in ("max_mf_over_tau", "contacts", "penetration", "jerk",
                                  "path_length", "dist_to_demos")] + [
            "naive_contacts", "naive_penetration", "naive_jerk", "naive_path_length",
            "naive_dist_to_demos", "n_demonstrations", "tau"]
    for key in keys:
        assert [s for s, _ in tracker.metric_history(result.parent_run_id, key)] == [0, 1], key
    naive = tracker.metric_history(result.parent_run_id, "naive_contacts")
    assert all(v > 0 for _, v in naive)  # the baseline goes through the wall, every round
    folder = tracker.artifact_dir(result.parent_run_id)
    for name in ("round-0/latent_mf.png", "round-1/latent_mf.png", "ee_paths.png"):
        assert (folder / name).read_bytes().startswith(b"\x89PNG"), name
    from geoal.data.panda import render_frames

    if render_frames(PandaScene(), HOME[None], n=1) is not None:  # OpenGL here: frames expected
        assert (folder / "frames.png").read_bytes().startswith(b"\x89PNG")
