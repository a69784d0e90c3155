"""bench.executors on constructed inputs: which (method, episode) pairs the work units hold (every
pending episode exactly once, the latency subset serial, batches of at most B, the check slot only in
a last batch with room), and the cost rows of a report (seconds per serial / batched episode,
speed-up) against the same numbers computed by hand with plain Python sums."""
from __future__ import annotations

import types

import pytest

from bench.executors import Execution, make_units
from bench.report import timing_markdown, timing_summary

EXP = types.SimpleNamespace(settings=("a", "b"), methods=("baseline", "psmc"), episodes=12)


def _pending():
    """(setting, method) -> pending episodes, with holes (a resumed run: some episodes on disk)."""
    return {("a", "baseline"): [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11],
            ("a", "psmc"): [1, 3, 4, 5, 9, 11],
            ("b", "baseline"): [],
            ("b", "psmc"): [0, 2, 7, 8, 10]}


def _pairs(units):
    return [(u.setting, m, e) for u in units for m, e in u.pairs]


def _expected_pairs(pending):
    return sorted((s, m, e) for (s, m), es in pending.items() for e in es)


@pytest.mark.parametrize("shard", [None, 1, 5])
def test_serial_units_hold_every_pending_episode_once_in_index_order(shard):
    """Serial runs: the units' pairs are exactly the pending (setting, method, episode) triples (none
    dropped, none repeated), each unit has at most ``shard`` episode indices, and within a setting the
    units run the episodes in increasing index order (the serial runner's order)."""
    pending = _pending()
    units = make_units(EXP, pending, Execution(shard_episodes=shard))
    assert sorted(_pairs(units)) == _expected_pairs(pending)
    assert len(_pairs(units)) == len(set(_pairs(units)))
    assert all(u.kind == "serial" and not u.checks for u in units)
    for u in units:
        episodes = [e for _, e in u.pairs]
        assert episodes == sorted(episodes)
        if shard is not None:
            assert len(set(episodes)) <= shard
    for s in EXP.settings:
        order = [e for u in units if u.setting == s for _, e in u.pairs]
        assert order == sorted(order)


def test_batched_units_split_latency_subset_batches_and_the_check_slot():
    """Batched runs with B = 4 and a latency subset of 3: the serial units hold exactly the pending
    episodes < 3 (all methods), the batch units one method's pending episodes >= 3 in order, cut into
    runs of 4 (by hand: a/baseline 3..6, 7..10, 11; a/psmc 3,4,5,9 then 11; b/psmc 7,8,10); only the
    last batch of a (setting, method) with a free slot recomputes episode 0."""
    pending = _pending()
    units = make_units(EXP, pending, Execution(batch_episodes=4, latency_episodes=3))
    assert sorted(_pairs(units)) == _expected_pairs(pending)
    serial = [u for u in units if u.kind == "serial"]
    assert sorted(_pairs(serial)) == sorted(t for t in _expected_pairs(pending) if t[2] < 3)
    batches = {(u.setting, u.pairs[0][0], tuple(e for _, e in u.pairs)): u.checks for u in units if u.kind == "batch"}
    assert batches == {
        ("a", "baseline", (3, 4, 5, 6)): (),
        ("a", "baseline", (7, 8, 9, 10)): (),
        ("a", "baseline", (11,)): (0,),
        ("a", "psmc", (3, 4, 5, 9)): (),
        ("a", "psmc", (11,)): (0,),
        ("b", "psmc", (7, 8, 10)): (0,),
    }
    # no latency subset: nothing to check against
    units = make_units(EXP, pending, Execution(batch_episodes=4, latency_episodes=0))
    assert all(not u.checks for u in units) and all(u.kind == "batch" for u in units)
    assert sorted(_pairs(units)) == _expected_pairs(pending)


def _serial(wall):
    return {"wall_s": wall}


def _batched(batch_wall, episodes, size, mode="map"):
    return {"wall_s": None, "batch": {"wall_s": batch_wall, "episodes": episodes, "size": size, "mode": mode}}


def test_timing_rows_are_the_mean_wall_clock_and_the_batch_share_per_episode():
    """psmc: serial episodes of 2, 3 and 7 s (mean 4 s); batched episodes from a batch of 3 episodes
    in 6 s (2 s each, three records) and a batch of 1 episode in 5 s (5 s): per-episode mean
    (2 + 2 + 2 + 5) / 4 = 2.75 s, speed-up 4 / 2.75. baseline: serial only. Computed by hand, not
    by the code's formula (a share by batch size instead of episodes, or a mean over batches instead
    of episodes, gives other numbers)."""
    records = {
        "psmc": [_serial(2.0), _serial(3.0), _serial(7.0)]
        + [_batched(6.0, 3, 4)] * 3 + [_batched(5.0, 1, 2, "vmap")],
        "baseline": [_serial(1.0), _serial(2.0)],
    }
    t = timing_summary(records)
    assert t["psmc"]["serial_episodes"] == 3 and t["psmc"]["serial_s"] == pytest.approx(4.0)
    assert t["psmc"]["batched_episodes"] == 4 and t["psmc"]["batched_s"] == pytest.approx(2.75)
    assert t["psmc"]["speedup"] == pytest.approx(4.0 / 2.75)
    assert t["psmc"]["batch_sizes"] == [2, 4] and t["psmc"]["batch_modes"] == ["map", "vmap"]
    assert t["baseline"] == {"serial_episodes": 2, "serial_s": pytest.approx(1.5), "batched_episodes": 0,
                             "batched_s": None, "batch_sizes": [], "batch_modes": [], "speedup": None}
    rows = {cells[0]: cells for cells in ([c.strip() for c in line.strip("|").split("|")]
                                          for line in timing_markdown(t).splitlines()[4:])}
    assert rows["psmc"] == ["psmc", "3", "4.0000", "4", "2,4 map,vmap", "2.7500", "1.5x"]
    assert rows["baseline"] == ["baseline", "2", "1.5000", "0", "—", "—", "—"]


def test_no_batched_episode_means_no_execution_section():
    assert timing_markdown(timing_summary({"psmc": [_serial(1.0)]})) == ""


def test_both_unit_executors_have_the_protocol_methods_with_its_parameters():
    from bench.executors import LocalUnitExecutor, RayUnitExecutor, UnitExecutor
    from tests.helpers.protocols import mismatched_methods

    for cls in (LocalUnitExecutor, RayUnitExecutor):
        assert not mismatched_methods(cls, UnitExecutor, ("run", "describe", "close"))


@pytest.mark.parametrize("field, value", [("batch_episodes", 0), ("shard_episodes", 1.5), ("ray_num_cpus", True),
                                          ("latency_episodes", -1), ("max_retries", None)])
def test_an_execution_with_a_bad_count_is_refused_naming_the_field(field, value):
    """Built in code (the command line's types refuse these first): the counts are checked by kind, None only
    where it means "unset"."""
    with pytest.raises(ValueError, match=f"^{field}: expected"):
        Execution(**{field: value})
    Execution(batch_episodes=None, shard_episodes=None, ray_num_cpus=None, latency_episodes=0, max_retries=0)


@pytest.mark.parametrize("fields, message", [({"ray_num_cpus": 2}, "ray_num_cpus is only used with executor='ray'"),
                                             ({"ray_address": "head:6379"}, "ray_address is only used with"),
                                             ({"executor": "ray", "ray_address": "head:6379", "ray_num_cpus": 2},
                                              "ray_num_cpus is only for a local cluster .* ray_address='head:6379'")])
def test_ray_fields_that_would_be_ignored_are_refused_naming_them(fields, message):
    """Each was dropped without a word (num_cpus means nothing to a cluster joined); "local" starts a cluster."""
    with pytest.raises(ValueError, match=message):
        Execution(**fields)
    Execution(executor="ray", ray_address="local", ray_num_cpus=2)
