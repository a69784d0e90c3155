"""The Meta-World bridge is an exact clone (real MuJoCo, no mocks): a restored state steps bit for bit
like the original, through grasps and contacts, whatever the simulator did before: another instance
with another history, the same instance later, another pool worker, another batch composition; on the
benchmark's pick-place-v3 and on a task the benchmark does not use (basketball-v3: a grasped ball).
Each check is also run against a planted bug (Python-side attributes not restored; the warm start
dropped from the MuJoCo state) and must catch it."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tests.helpers.metaworld_sims import expert_trajectory, replay_mismatches, shared_sim, shared_world
from worldmodels.metaworld.world import MetaWorldState, bits_to_sim, sim_to_bits

pytestmark = [pytest.mark.metaworld, pytest.mark.xdist_group("metaworld_pool")]  # one worker: one shared pool

STEPS = 80  # 10 chunks: the experts grasp around steps 25-50 and carry the object on


def _busy(sim, seed):
    """Give ``sim`` another history: episodes of other settings and random actions."""
    rng = np.random.default_rng(seed)
    for setting in ("heavy_object", "slippery_object", "unseen_position"):
        rec = sim.reset(int(rng.integers(1 << 30)), setting)
        sim.step({"sim": rec["sim"], "script": rec["script"]}, rng.uniform(-1, 1, (1, 16, 4)).astype(np.float32))


@pytest.fixture(scope="module", params=["pick-place-v3", "basketball-v3"])
def original(request):
    """(task, records, actions, success) of the expert's native run on instance A."""
    sim = shared_sim(request.param)
    records, actions, success = expert_trajectory(sim, 11, "training", STEPS)
    return request.param, records, actions, success


def test_the_trajectory_goes_through_contact(original):
    task, records, actions, success = original
    sim = shared_sim(task)
    import mujoco

    m, d = sim.env.model, sim.env.data
    def in_object(b):  # the object's body or one below it
        while b > 0 and b != sim.main_body:
            b = int(m.body_parentid[b])
        return b == sim.main_body

    obj = {g for g in range(m.ngeom) if in_object(int(m.geom_bodyid[g]))}
    pads = {m.geom("leftpad_geom").id: "left", m.geom("rightpad_geom").id: "right"}
    grasped = []
    for rec in records:
        sim.restore(rec["sim"][0])
        mujoco.mj_forward(m, d)  # contacts of the restored state (restore computes positions only)
        touching = {pads[g] for c in d.contact[:d.ncon] for g, h in ((c.geom1, c.geom2), (c.geom2, c.geom1))
                    if g in pads and h in obj}
        grasped.append(touching == {"left", "right"})
    # the gripper closed on the object for several chunks: both finger pads in contact with its geoms
    assert sum(grasped) >= 2, f"{task}: grasped at {grasped}; the replays would not cover contact"


def test_another_instance_with_another_history_replays_bit_for_bit(original):
    task, records, actions, _ = original
    other = shared_sim(task, seed=5)
    _busy(other, 1)
    assert replay_mismatches(other, records, actions) == []


def test_the_same_instance_later_replays_bit_for_bit(original):
    task, records, actions, _ = original
    sim = shared_sim(task)
    _busy(sim, 2)
    assert replay_mismatches(sim, records, actions) == []


@pytest.mark.parametrize("bug", ["restore_py", "warm_start"])
def test_planted_bugs_are_caught(original, bug):
    """Python-side attributes not restored (restore_py=False) / the warm start dropped from the
    MuJoCo state (warm_start=False): the same replay check must find mismatches."""
    task, records, actions, _ = original
    buggy = shared_sim(task, seed=7, **{bug: False})
    _busy(buggy, 3)
    assert replay_mismatches(buggy, records, actions) != []


def test_pool_workers_and_batch_composition_do_not_matter():
    """Every boundary state of the expert's run, stepped as one vmapped batch on the pool (rows cut
    over 2 workers, 4 slices each) in two different orders and as a sub-batch, equals the original."""
    task = "pick-place-v3"
    records, actions, _ = expert_trajectory(shared_sim(task), 11, "training", STEPS)
    pool = shared_world(task, "pool", 2)
    C = len(actions)
    states = MetaWorldState(jnp.asarray(sim_to_bits(np.concatenate([r["sim"] for r in records[:C]]))),
                            jnp.asarray(np.concatenate([r["script"] for r in records[:C]])),
                            jnp.asarray(np.concatenate([r["obs"] for r in records[:C]])))
    want = np.concatenate([r["sim"] for r in records[1:]])
    step = jax.jit(jax.vmap(pool.step))
    keys = jax.random.split(jax.random.key(0), C)
    for order in (np.arange(C), np.random.default_rng(0).permutation(C), np.arange(C)[::3]):
        sub = jax.tree.map(lambda x: x[order], states)
        got, _ = step(sub, jnp.asarray(actions[order]), keys[order])
        assert np.array_equal(bits_to_sim(np.asarray(got.sim)), want[order]), f"order {order}"
