"""The simulator policies' command lines (``python -m policies.maniskill_policy``, ``... metaworld_policy``;
policies.cache.load_or_train_command): options are parsed before anything is loaded or trained, so
``--help`` and a bad option cost nothing (``--help`` started a minutes-long training before), and the
command loads or trains the config of ``--seed`` in ``--cache-dir``."""
import json
import subprocess
import sys

import pytest

from policies.cache import load_or_train_command
from policies.metaworld_policy import MetaWorldTrainConfig
from tests.helpers.paths import ROOT


def test_help_trains_nothing_and_names_the_options(tmp_path):
    res = subprocess.run([sys.executable, "-m", "policies.metaworld_policy", "--help"], cwd=tmp_path,
                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert "--cache-dir" in res.stdout and "--seed" in res.stdout
    assert list(tmp_path.iterdir()) == []  # no .cache/ made, nothing collected


def test_the_command_loads_its_seeds_config_from_its_cache_dir(tmp_path, capsys):
    calls = []

    def load_or_train(cache_dir, config, verbose):
        calls.append((cache_dir, config, verbose))
        return None, {"config": config.to_json()}

    argv = ["--cache-dir", str(tmp_path), "--seed", "3"]
    assert load_or_train_command("prog", "policy", load_or_train, MetaWorldTrainConfig, ".cache/policies", argv) == 0
    assert calls == [(str(tmp_path), MetaWorldTrainConfig(seed=3), True)]
    assert json.loads(capsys.readouterr().out)["config"]["seed"] == 3
    with pytest.raises(SystemExit) as exc:
        load_or_train_command("prog", "policy", load_or_train, MetaWorldTrainConfig, ".cache/policies",
                              ["--seeds", "3"])
    assert exc.value.code == 2 and len(calls) == 1  # refused before the call


@pytest.mark.parametrize("argv, message", [(["--seed", "-1"], "argument --seed: must be >= 0, got -1"),
                                           (["--seed", str(2**32)], f"argument --seed: must be <= {2**32 - 1}")])
def test_a_seed_outside_32_bits_is_refused_by_argparse_naming_the_option(argv, message, capsys):
    # before: the training config's ValueError traceback (toy) or numpy's bare error (simulators)
    from policies import toy_policy

    calls = []
    with pytest.raises(SystemExit) as exc:
        load_or_train_command("prog", "policy", lambda *a, **k: calls.append(a), MetaWorldTrainConfig,
                              ".cache/policies", argv)
    assert exc.value.code == 2 and not calls and message in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        toy_policy.main(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_the_toy_command_refuses_an_unknown_setting_before_it_trains(monkeypatch, capsys):
    # it trained the policy (tens of seconds) and then failed on the setting
    from policies import toy_policy

    monkeypatch.setattr(toy_policy, "load_or_train_toy_policy", lambda *a, **k: pytest.fail("trained first"))
    with pytest.raises(SystemExit) as exc:
        toy_policy.main(["--settings", "training", "nope"])
    assert exc.value.code == 2 and "argument --settings: invalid choice: 'nope'" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["-1", "nan", "abc"])
def test_the_toy_command_refuses_a_bad_temperature_before_it_trains(value, monkeypatch, capsys):
    # a negative temperature trained the policy first, then failed in sample_chunk
    from policies import toy_policy

    monkeypatch.setattr(toy_policy, "load_or_train_toy_policy", lambda *a, **k: pytest.fail("trained first"))
    with pytest.raises(SystemExit) as exc:
        toy_policy.main([f"--temperature={value}"])
    assert exc.value.code == 2 and "argument --temperature: must" in capsys.readouterr().err
