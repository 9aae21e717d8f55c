"""Round-0 restarts chosen on data-labelled check pairs (`geoal.selection`,
`geoal.stream.initial_fit`): the labels against observations whose parts are known, and the
loop's choice against each restart trained and judged on its own."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from geoal.selection import CheckPairs, check_pairs, data_parts, errors


def two_segments(n: int = 400, seed: int = 0) -> tuple[torch.Tensor, np.ndarray]:
    """(2n + 3, 5) observations on two segments 10 apart, and three stragglers far from both;
    (2n + 3,) the segment of each row (0, 1; 2 for the stragglers)."""
    g = torch.Generator().manual_seed(seed)
    t = torch.rand(2 * n, 1, generator=g)
    x = torch.zeros(2 * n, 5)
    x[:, :1] = t
    x[n:, 1] = 10.0  # the second segment
    x += 0.01 * torch.randn(x.shape, generator=g)
    stragglers = torch.tensor([[0.5, 5.0, 0, 0, 0], [0.5, 5.0, 3, 0, 0], [0.5, 5.0, 0, 3, 0]])
    return torch.cat([x, stragglers]), np.r_[np.zeros(n), np.ones(n), 2 * np.ones(3)]


def test_parts_are_the_segments_and_pairs_are_labelled_by_them():
    """Each segment is one part of the k-NN graph (a chain of short edges), the gap between
    them no edge; pairs inside one part join rows of one segment, pairs across join rows of
    the two; the stragglers (a part of a handful) are in no pair."""
    x, segment = two_segments()
    parts = data_parts(x[:800], knn=8, max_edge=3.0)
    assert len(np.unique(parts)) == 2
    assert all(len(np.unique(parts[segment[:800] == s])) == 1 for s in (0, 1))
    pairs = check_pairs(x, 25, torch.Generator().manual_seed(1), nodes=len(x))
    assert len(pairs.across) == 50 and pairs.across.sum() == 25
    a, b = segment[pairs.first], segment[pairs.second]
    assert not np.isin([2], np.r_[a, b]).any(), "a straggler was paired"
    assert np.array_equal(a != b, pairs.across)
    assert (pairs.first != pairs.second).all()


def test_check_pairs_are_determined_by_the_generator():
    x, _ = two_segments()
    one, two, other = (check_pairs(x, 10, torch.Generator().manual_seed(s), nodes=300)
                       for s in (3, 3, 4))
    assert np.array_equal(one.first, two.first) and np.array_equal(one.second, two.second)
    assert not np.array_equal(one.first, other.first)


def test_one_part_gives_no_pair_across_and_none_too_small_refuses():
    x, _ = two_segments()
    pairs = check_pairs(x[:400], 10, torch.Generator().manual_seed(0))
    assert len(pairs.across) == 10 and not pairs.across.any()
    with pytest.raises(ValueError, match="no part of the data"):
        check_pairs(x[:400], 10, torch.Generator().manual_seed(0), min_part=1.01)


def test_errors_count_flagged_inside_and_passed_across():
    pairs = CheckPairs(np.arange(4), np.arange(4), np.array([False, False, True, True]))
    assert errors(np.array([False, False, True, True]), pairs) == 0
    assert errors(np.array([True, False, False, True]), pairs) == 2
    assert errors(np.array([True, True, False, False]), pairs) == 4


def test_initial_restarts_keep_the_restart_with_the_fewest_check_errors():
    """`initial_fit` with 3 restarts keeps the restart that `check_errors` scores lowest when
    each restart's training is made and judged alone (the first of the fewest), and restart 0
    is the run's single training. The arc trained 30 + 15 steps and judged by `mf` gives its
    restarts different scores, so keeping the first restart would fail."""
    from geoal.fit import fit
    from geoal.seeding import restart_seed
    from geoal.stream import check_errors, initial_check_pairs, initial_fit
    from tests.test_experiments import arc_config, experiment

    cfg = arc_config()
    cfg = cfg.model_copy(update={  # short trainings: the choice, not the fit, is tested
        "train": cfg.train.model_copy(update={"warmup_steps": 30, "rbf_steps": 15}),
        "stream": cfg.stream.model_copy(
            update={"initial_restarts": 3, "check_pairs": 4, "decision": "mf"})})
    x = torch.as_tensor(experiment(cfg).initial_data())
    kept = initial_fit(cfg, x, cfg.seed)
    checks = initial_check_pairs(x, cfg.stream, cfg.seed)
    assert checks.across.sum() == 4, "the arc's two ends are not two parts"
    alone = [fit(cfg, x, restart_seed(cfg.seed, k), n_initial=len(x)) for k in range(3)]
    errs = [check_errors(f, cfg.stream, cfg.seed, x, checks) for f in alone]
    k = int(np.argmin(errs))
    assert k > 0, f"restart 0 scores lowest ({errs}): the choice is not exercised"
    assert kept.metrics["initial_restart"] == k and kept.metrics["check_errors"] == errs[k]
    state = kept.model.state_dict()
    assert all(torch.equal(state[n], alone[k].model.state_dict()[n]) for n in state)
    single = initial_fit(cfg.model_copy(update={"stream": cfg.stream.model_copy(
        update={"initial_restarts": 1})}), x, cfg.seed)
    assert all(torch.equal(v, alone[0].model.state_dict()[n])
               for n, v in single.model.state_dict().items())
    assert "initial_restart" not in single.metrics


def test_restarts_without_check_pairs_refuse_before_training(tmp_path):
    """Data in which no part holds two observations to pair (here one observation): one clear
    message naming the setting and the fix, before anything trains."""
    from geoal.errors import ConfigError
    from geoal.stream import initial_fit
    from tests.test_experiments import arc_config

    cfg = arc_config()
    cfg = cfg.model_copy(update={"stream": cfg.stream.model_copy(update={"initial_restarts": 2})})
    with pytest.raises(ConfigError, match="stream.initial_restarts=1"):
        initial_fit(cfg, torch.zeros(1, 2), 0)

