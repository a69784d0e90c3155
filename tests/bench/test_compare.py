"""``python -m bench compare``: runs of the real tabular world under two world models, side by side,
with each row naming its setting and the paired differences read from the runs' summary.json."""
import json

import numpy as np

import bench.__main__ as cli
from bench.experiment import Experiment, build_report, run_config, run_experiment
from bench.methods import MethodSpec
from bench.profiles import Profile
from bench.store import RunStore
from policies.tabular import TabularPolicy
from worldmodels.discrete import TabularWorld

PROFILE = Profile(name="tiny", episodes=6, replan_every=3, note="tiny test scale",
                  methods=(MethodSpec.decoding("baseline", 0.6),
                           MethodSpec.power_smc("psmc", num_particles=8, horizon=3, ramp_chunks=0)))


def noisy_world():
    """3 states; chunk 1 usually leads to the success state 2, chunk 0 usually does not."""
    t = np.array([[[0.8, 0.1, 0.1], [0.1, 0.1, 0.8]]] * 3)
    world = TabularWorld.from_probs(t, success_states=np.array([False, False, True]), num_bins=2)
    return world, TabularPolicy(np.array([[[0.5, 0.0]], [[0.0, 0.0]], [[0.0, 2.0]]], np.float32))


def run(out, world_model):
    world, policy = noisy_world()
    exp = Experiment(run="tabular", profile=PROFILE, methods=("baseline", "psmc"), settings=("training", "shifted"),
                     axes={"training": ["training"], "shift": ["shifted"]}, episodes=6, seed=0, replan_every=3,
                     world_model=world_model, world_for_setting=lambda s: world, policy=policy,
                     world_info={"name": "noisy"}, policy_info={"name": "tabular"}, episode_steps=6, chunk_len=1)
    with RunStore.open(str(out), run_config(exp), resume=False) as store:
        run_experiment(exp, store, progress=False, log=lambda s: None)
        build_report(exp, store, num_resamples=50, make_plot=False)
    return json.load(open(out / "summary.json"))


def test_compare_names_each_setting_and_reads_the_paired_differences(tmp_path, capsys):
    clone = run(tmp_path / "clone", "clone")
    resampled = run(tmp_path / "resampled", "resampled")
    assert clone["world_model"] == "clone" and clone["replan_every"] == 3
    assert clone["diagnostics"]["psmc"]["plans per episode"] == 2.0
    out_md = tmp_path / "compare.md"
    assert cli.main(["compare", str(tmp_path / "clone"), str(tmp_path / "resampled"), "--out", str(out_md)]) == 0
    md = capsys.readouterr().out
    assert md.strip() == out_md.read_text().strip()
    assert "| `clone`, replan every 3 (tiny, 6 ep.) | Training (IND) |" in md
    assert "| `resampled`, replan every 3 (tiny, 6 ep.) | Training (IND) |" in md
    diff = clone["differences_to_baseline"]["ood_average"]["psmc"]["success_once"]
    expected = f"{diff['value']:+.3f} [{diff['low']:+.3f}, {diff['high']:+.3f}]"
    ood_rows = [line for line in md.splitlines() if "| OOD average | Success@once" in line]
    assert len(ood_rows) == 2 and expected in ood_rows[0].replace("**", "")
    assert "2 plans" in md and "1.00x" in md
    values = [line for line in md.splitlines() if "| OOD average |" in line][0]
    base = resampled["ood_average"]["baseline"]
    assert f"{base['success_once']['value']:.3f} / {base['success_at_end']['value']:.3f}" in \
        [line for line in md.splitlines() if "| OOD average |" in line][1]
    assert values.count("/") == 4
    assert cli.main(["compare", str(tmp_path / "clone"), "--per-setting", "actions"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| Shifted |")]
    d = clone["differences_to_baseline"]["settings"]["shifted"]["psmc"]["actions"]
    assert len(rows) == 1 and f"{d['value']:+.2f} [{d['low']:+.2f}, {d['high']:+.2f}]" in rows[0].replace("**", "")


def test_compare_refuses_a_folder_without_summary(tmp_path):
    import pytest

    with pytest.raises(SystemExit, match="summary.json not found"):
        cli.main(["compare", str(tmp_path)])
