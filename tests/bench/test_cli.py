"""The command line: `python -m bench --help` lists the runs without importing them, `bench toy
--help` explains every option, bad arguments exit with status 2 and a message naming the option."""
import os
import subprocess
import sys

import pytest

import bench.__main__ as cli
from bench.store import writable_folder

TOY_OPTIONS = ["--profile", "--methods", "--settings", "--episodes", "--out", "--resume", "--seed",
               "--replan-every", "--horizon", "--bootstrap", "--stop-after", "--report-only", "--policy-cache"]


def test_top_level_help_lists_runs_and_imports_no_run_module():
    code = ("import sys; import bench.__main__ as m\n"
            "try:\n    m.main(['--help'])\nexcept SystemExit:\n    pass\n"
            "assert not [n for n in sys.modules if n in ('jax', 'bench.toy', 'bench.maniskill', 'bench.perf')], "
            "sorted(n for n in sys.modules if n.startswith(('jax', 'bench')))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    for run in ("toy", "maniskill", "perf"):
        assert run in res.stdout


def test_toy_help_explains_each_option(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["toy", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for option in TOY_OPTIONS:
        assert option in text
    for phrase in ("quick", "paper", "receding horizon", "never rerun", "baseline", "psmc", "mid_episode_reposition"):
        assert phrase in text


@pytest.mark.parametrize("argv, message", [
    (["--methods", "baseline", "fancy"], "--methods: unknown name 'fancy'"),
    (["--settings", "vision,moon"], "--settings: unknown name 'moon'"),
    (["--episodes", "0"], "argument --episodes: must be >= 1"),
    (["--episodes", "many"], "argument --episodes: must be an integer"),
    (["--replan-every", "11"], "--replan-every: 11 exceeds the planning horizon"),
    (["--profile", "huge"], "--profile: invalid choice: 'huge'"),
    (["--horizon", "3", "--replan-every", "4"], "--replan-every: 4 exceeds the planning horizon"),
    (["--horizon", "0"], "argument --horizon: must be >= 1"),
    (["--learned-members", "3"], "--learned-members: needs --world-model learned"),
    (["--learned-model", "tiny"], "--learned-model: needs --world-model learned"),  # dropped without a word
    (["--learned-cache", "c"], "--learned-cache: needs --world-model learned"),
    (["--world-model", "learned", "--learned-rounds", "-1"], "argument --learned-rounds: must be >= 0"),
    (["--seed", "-1"], "argument --seed: must be >= 0"),  # numpy's seed sequences take no negative seed: the report failed
    (["--policy-seed", "-1"], "argument --policy-seed: must be >= 0"),
    (["--seed", str(2**32)], "argument --seed: must be <= 4294967295"),  # PRNGKey(2**32) is PRNGKey(0)
    (["--executor", "ray", "--ray-address", "nohost"], "--ray-address: a Ray address is HOST:PORT"),
    (["--ray-address", "auto"], "--ray-address: needs --executor ray"),
    (["--batch-mode", "vmap"], "--batch-mode: needs --batch-episodes"),  # it was dropped without a word
    (["--latency-episodes", "0"], "--latency-episodes: needs --batch-episodes"),
])
def test_bad_arguments_exit_2_naming_the_option(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        cli.main(["toy", *argv, "--out", str(tmp_path / "x")])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()  # refused before any work


def test_unusable_out_folder_is_a_clear_error(capsys, tmp_path):
    assert cli.main(["toy", "--report-only", "--out", str(tmp_path / "empty")]) == 2
    assert "holds no run" in capsys.readouterr().err


def test_a_folder_the_run_cannot_write_is_refused_before_any_work(capsys, tmp_path):
    """--out is checked when the options are parsed (exit 2 naming it), not when the run first writes there
    (a traceback after the policy's training); a folder that can be made passes and is not made by the
    check (its probe folder is removed). A cache folder that cannot be made (--policy-cache, --learned-cache)
    is an error line with exit 2 before anything trains (not probed at parsing: a cache that holds its entry
    is read, never written)."""
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    safe = ["--policy-init", "random", "--policy-cache", str(tmp_path / "policies"), "--out", str(tmp_path / "run"),
            "--profile", "smoke", "--settings", "training", "--episodes", "1", "--no-progress", "--no-plot"]
    for path, message in ((a_file, "is not a folder"), (a_file / "x" / "y", "cannot create")):
        with pytest.raises(SystemExit) as exc:
            cli.main(["toy", *safe, "--out", str(path)])
        assert exc.value.code == 2
        assert "argument --out: " in (err := capsys.readouterr().err) and message in err, err
    assert writable_folder(str(tmp_path / "new" / "deeper")) == str(tmp_path / "new" / "deeper")
    assert os.listdir(tmp_path) == ["a_file"]  # nothing made, nothing run
    assert cli.main(["toy", *safe, "--world-model", "learned", "--learned-cache", str(a_file / "m")]) == 2
    err = capsys.readouterr().err
    assert f"error: cache_dir: cannot create the cache folder '{a_file / 'm'}'" in err and "Traceback" not in err
    assert not (tmp_path / "run" / "episodes").exists()  # no episode ran


def test_no_run_prints_help(capsys):
    assert cli.main([]) == 2
    assert "toy" in capsys.readouterr().out


def test_horizon_scales_the_planners_and_leaves_decoding_alone():
    from bench.profiles import PAPER

    short = PAPER.with_horizon(3)
    assert short.method("baseline") == PAPER.method("baseline")
    smc, mh = short.method("psmc").config(), short.method("mh").config()
    assert (smc.horizon, smc.ramp_chunks, smc.num_particles, float(smc.alpha)) == (3, 3, 64, 2.5)  # ceil(7 * 3 / 10)
    assert (mh.horizon, mh.block_size, mh.num_steps) == (3, 3, 64)  # B = P stays the whole plan
    assert short.method("psmc-adaptive").config().horizon == 3  # optional methods too
    assert short.replan_every == 3 and PAPER.with_horizon(10) == PAPER
    with pytest.raises(ValueError, match="horizon"):
        PAPER.with_horizon(0)


def test_learned_world_model_defaults_to_the_best_measured_configuration():
    import argparse

    from bench import toy

    def parsed(*argv):
        parser = argparse.ArgumentParser()
        toy.add_arguments(parser)
        args = parser.parse_args(list(argv))
        toy.apply_learned_defaults(parser, args)
        return args

    args = parsed("--world-model", "learned")
    assert {k: getattr(args, k) for k in toy.LEARNED_DEFAULTS} == toy.LEARNED_DEFAULTS
    paper = parsed("--world-model", "learned", "--replan-every", "10", "--horizon", "10", "--learned-members", "1",
                   "--learned-rounds", "0")  # the paper's protocol in the model stays one set of flags away
    assert (paper.replan_every, paper.horizon, paper.learned_members, paper.learned_rounds) == (10, 10, 1, 0)
    clone = parsed()  # the other world models keep the profile's protocol
    assert clone.replan_every is None and clone.horizon is None and clone.learned_members is None


@pytest.mark.parametrize("run, loader", [
    ("toy", "bench.toy.load_policy"), ("sweep", "bench.sweep.load_policy"),
    pytest.param("maniskill", "bench.maniskill.load_or_train", marks=pytest.mark.maniskill),
    pytest.param("metaworld", "bench.metaworld.load_or_train", marks=pytest.mark.metaworld)])
@pytest.mark.parametrize("resume, message", [(False, "already holds a run"), (True, "refusing to mix results")])
def test_a_folder_it_must_not_use_is_refused_before_the_policy_is_loaded(run, loader, resume, message, tmp_path,
                                                                         monkeypatch, capsys):
    # the trained policy can take minutes to load or train (Meta-World: 15-20); the refusal came after it
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.json").write_text('{"world_model": "resampled"}')  # another run's folder
    monkeypatch.setattr(loader, lambda *a, **k: pytest.fail("the policy was loaded before the folder was checked"))
    assert cli.main([run, "--out", str(out), *(["--resume"] if resume else [])]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("run, loader", [("toy", "bench.toy.load_or_train_toy_policy"),
                                         ("sweep", "bench.toy.load_or_train_toy_policy")])
def test_a_resume_with_another_policy_seed_or_init_is_refused_before_the_policy_is_loaded(run, loader, tmp_path,
                                                                                        monkeypatch, capsys):
    # the policy's fingerprint is compared once it exists: --policy-seed 1 or a forgotten --policy-init random
    # trained a policy (Meta-World: 15-20 min) before the refusal
    out = str(tmp_path / "run")
    grid = ["--alpha", "2", "--particles", "4", "--horizon", "2"] if run == "sweep" else ["--profile", "smoke",
                                                                                          "--methods", "baseline"]
    argv = [run, *grid, "--settings", "training", "--episodes", "1", "--out", out, "--no-progress", "--no-plot"]
    assert cli.main([*argv, "--policy-init", "random"]) == 0
    capsys.readouterr()
    monkeypatch.setattr(loader, lambda *a, **k: pytest.fail("the policy was loaded before the folder was checked"))
    for more, message in ((["--policy-init", "random", "--policy-seed", "1"], "policy.seed (--policy-seed): 0 in the "
                           "folder, 1 now"),
                          ([], "policy.name (--policy-init): 'toy_policy (random)' in the folder, 'trained' now")):
        assert cli.main([*argv, "--resume", *more]) == 2
        assert message in capsys.readouterr().err
    assert cli.main([*argv, "--resume", "--policy-init", "random"]) == 0  # the same options resume


@pytest.mark.parametrize("run, argv, dest, expected", [
    ("toy", ["--methods", "psmc", "--methods", "mh"], "methods", ["psmc", "mh"]),
    ("toy", ["--settings", "training", "--settings", "vision"], "settings", ["training", "vision"]),
    ("sweep", ["--alpha", "2", "--alpha", "3", "4"], "alpha", [2.0, 3.0, 4.0]),
    ("sweep", ["--particles", "8", "--particles", "16"], "particles", [8, 16]),
    ("compare", ["a", "b", "--splits", "training", "--splits", "vision"], "splits", ["training", "vision"]),
    pytest.param("metaworld", ["--tasks", "push-v3", "--tasks", "drawer-open-v3"], "tasks",
                 ["push-v3", "drawer-open-v3"], marks=pytest.mark.metaworld)])
def test_a_list_option_given_twice_keeps_both_lists(run, argv, dest, expected):
    # argparse's default keeps the last one only: `--alpha 2 --alpha 3` ran a sweep of alpha 3 alone, without a word
    parser, _, _ = cli.build_parser([run])
    assert getattr(parser.parse_args([run, *argv]), dest) == expected


@pytest.mark.parametrize("run", ["toy", "sweep", pytest.param("metaworld", marks=pytest.mark.metaworld)])
def test_report_only_refuses_another_runs_folder_and_leaves_it_untouched(run, tmp_path, capsys):
    # `bench toy --report-only` on a Meta-World folder rewrote its results.md and summary.json with empty tables
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.json").write_text('{"run": "maniskill", "methods": {}}')
    assert cli.main([run, "--out", str(out), "--report-only"]) == 2
    assert (f"holds a 'maniskill' run, not a '{run}' one; rebuild its report with "
            f"`python -m bench maniskill --out {out} --report-only`") in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["config.json"]
