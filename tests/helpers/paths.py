"""Where things are: the repository root (the checkout under test) and its folders."""
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[2]          # tests/helpers/paths.py -> the repository root
NOTEBOOKS = ROOT / "notebooks"
