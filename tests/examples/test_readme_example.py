"""The README's usage example runs as written (it is examples/quickstart.py, verbatim)."""
import re
import runpy

from tests.helpers.paths import ROOT


def test_readme_example_is_the_quickstart_and_runs(capsys):
    readme = (ROOT / "README.md").read_text()
    section = readme.split("<!-- section: usage -->")[1].split("<!-- /section: usage -->")[0]
    block = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert block == (ROOT / "examples" / "quickstart.py").read_text()
    runpy.run_path(str(ROOT / "examples" / "quickstart.py"), run_name="__main__")
    printed = capsys.readouterr().out
    assert printed.startswith("(10, 4)")  # plan shape int32[P=10, J=4]
