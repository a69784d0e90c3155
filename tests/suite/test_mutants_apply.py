"""``make mutate`` (tools/mutate.py) plants each bug by exact text edits of the current code and refuses to
start when an edit no longer occurs exactly once in its file. Code that moves on leaves such an edit behind
unnoticed until someone runs the tool (it happened twice: the batch-share timing mutant and the unbatched-leaves
one had lost their anchors in earlier moves). This checks, without running a mutant, that every edit still
applies exactly once and changes something, and that every test a mutant names first still exists."""
import importlib.util
import os

from tests.helpers.paths import ROOT


def _mutations():
    spec = importlib.util.spec_from_file_location("psmc_mutate_tool", os.path.join(ROOT, "tools", "mutate.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.MUTATIONS


def _read(path):
    with open(os.path.join(ROOT, path)) as f:
        return f.read()


def test_every_mutant_applies_once_and_names_tests_that_exist():
    problems = []
    for m in _mutations():
        text = _read(m.path)
        for original, mutated in m.edits:
            if text.count(original) != 1:
                problems.append(f"{m.name}: its edit occurs {text.count(original)} times in {m.path}")
            if original == mutated:
                problems.append(f"{m.name}: an edit that changes nothing")
        for target in m.tests:
            path, _, node = target.partition("::")
            if not os.path.isfile(os.path.join(ROOT, path)):
                problems.append(f"{m.name}: no test file {path}")
            elif node and f"def {node.split('::')[-1].split('[')[0]}(" not in _read(path):
                problems.append(f"{m.name}: no test {node} in {path}")
    assert not problems, "tools/mutate.py is out of date:\n" + "\n".join(problems)
