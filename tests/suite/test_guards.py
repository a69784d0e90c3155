"""The suite's own guards (tests/conftest.py) fail a run that would hide a gap: a skip outside the
``gpu`` marker (a test that silently stopped running, or an extra that failed to install) and a
file written into the checkout. Each case runs the real conftest in a throw-away git checkout with
one planted test file and reads the inner pytest's exit status and summary."""
import shutil
import subprocess
import sys

import pytest

from tests.helpers.paths import ROOT

PYTEST_INI = "[pytest]\nmarkers =\n    gpu: needs a GPU\n"

CASES = {
    "skip": ("import pytest\ndef test_a():\n    pytest.skip('the trained policy is not cached')\n", 1,
             "skips outside the gpu marker"),
    "module_skip": ("import pytest\npytest.importorskip('no_such_extra_installed')\ndef test_a():\n    pass\n", 1,
                    "skips outside the gpu marker"),
    "gpu_skip": ("import pytest\n@pytest.mark.gpu\ndef test_a():\n    pytest.skip('needs a CUDA GPU')\n", 0, None),
    "writes": ("import pathlib\ndef test_a():\n    d = pathlib.Path(__file__).parents[1] / '.cache'\n    d.mkdir()\n"
               "    (d / 'policy.npz').write_bytes(b'')\n", 1,
               "written into the checkout"),
    "clean": ("def test_a(tmp_path):\n    (tmp_path / 'x').write_text('fine')\n", 0, None),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_guard(case, tmp_path):
    source, status, message = CASES[case]
    checkout = tmp_path / "checkout"
    (checkout / "tests").mkdir(parents=True)
    shutil.copy(ROOT / "tests" / "conftest.py", checkout / "tests" / "conftest.py")
    (checkout / "pytest.ini").write_text(PYTEST_INI)
    (checkout / "tests" / "test_planted.py").write_text(source)
    subprocess.run(["git", "init", "-q"], cwd=checkout, check=True)
    env = {"PATH": "/usr/bin:/bin", "PSMC_TEST_CACHE": str(tmp_path / "cache"), "HOME": str(tmp_path)}
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist", "tests"],
                         cwd=checkout, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == status, res.stdout + res.stderr
    if message:
        assert message in res.stdout, res.stdout
