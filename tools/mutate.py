"""Mutation testing: plant each bug of a fixed list in a copy of the project, run the tests, and report
which tests catch it (``make mutate``; not part of ``make test``: it runs tests once per mutant).

Each mutant is one meaningful, realistic one-line bug (a wrong weight, a missing reweighting, a
broken genealogy, a table that pairs the wrong episodes, a resume that drops a file, ...), written as
exact source edits of the current psmc/, bench/, worldmodels/ or policies/. A mutant is applied to
a fresh copy of the project in a scratch folder (the working tree is never touched; the scratch
folder shadows the editable install through PYTHONPATH), then ``pytest -x`` runs the tests expected
to catch it (files or node ids) followed by every other test of the mutated package (tests/psmc/
for psmc/, tests/bench/ for bench/, ...), and stops at the first failure. A mutant counts as caught
only if the failing test passes on the unmutated code (checked by rerunning that one test on a
pristine copy), so a test that is broken anyway never "catches" anything. If an edit no longer
matches its file (the code moved on), the tool stops and names the mutant: update its edit, do not
drop it. Every run of the tool shares one test cache (PSMC_TEST_CACHE: the toy policy is trained
once, compiled programs are reused).

Results are written as they arrive to ``--out`` (JSON). ``--resume`` keeps a decided mutant only while
its edits, the mutated file and the tests it runs are unchanged (``digest``: their contents, with
tests/conftest.py and tests/helpers/). The table is printed at the end; the exit status is 1 if any
mutant survived.

    .venv/bin/python tools/mutate.py [--out results/mutate.json] [--only NAME ...] [--resume] [--list]
"""
from __future__ import annotations

import argparse
import glob
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from typing import NamedTuple

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
COPIED = ("psmc", "policies", "worldmodels", "bench", "tests", "examples", "notebooks", "README.md", "pyproject.toml")


class Mutation(NamedTuple):
    name: str
    path: str                 # the mutated file (psmc/, bench/, worldmodels/ or policies/)
    edits: tuple              # ((original, mutated), ...): each original occurs exactly once
    tests: tuple              # test files or node ids tried first (expected to catch it); then the package's tests
    why: str


CORE = "tests/psmc/test_core_examples.py"
EXACT = "tests/psmc/test_exact_agreement.py"

MUTATIONS = (
    Mutation("log_score not gathered at a resampling", "psmc/smc.py",
             (("log_score[idx], jnp.zeros_like", "log_score, jnp.zeros_like"),), (CORE,),
             "the A.6 ramp reweighting after a resampling uses the wrong particles' scores"),
    Mutation("ramp reweighting skipped", "psmc/smc.py",
             (("carry.log_weights + increment + stage_reweighting(a_now, a_next, log_score)",
               "carry.log_weights + increment"),), (CORE,),
             "the prefix is never moved from exponent a_m to a_{m+1} (A.6)"),
    Mutation("genealogy reads tokens before following the ancestor", "psmc/smc.py",
             (("        lineage = chunk_ancestors[lineage]\n        return lineage, chunk_tokens[lineage]",
               "        tokens_now = chunk_tokens[lineage]\n        return chunk_ancestors[lineage], tokens_now"),),
             ("tests/psmc/test_genealogy.py",), "plans are spliced from the wrong lineages"),
    Mutation("- log q_beta dropped from the increment", "psmc/smc.py",
             (("increment = a_now * log_q - log_q_beta + ", "increment = a_now * log_q + "),), (CORE,),
             "the weight forgets to divide by the proposal"),
    Mutation("evidence not reset after a resampling", "psmc/smc.py",
             (("jnp.zeros_like(log_w), log_n", "jnp.zeros_like(log_w), log_sum"),), (CORE,),
             "the next evidence increment is taken against the pre-resampling total"),
    Mutation("ESS checked off by one chunk", "psmc/schedule.py",
             (("return (m + 1) % resample_every == 0", "return m % resample_every == 0"),), (CORE, EXACT),
             "resampling checks after chunks D-1, 2D-1, ... instead of D, 2D, ..."),
    Mutation("wrong exponent at the final correction", "psmc/schedule.py",
             (("return exponents.at[horizon].set(alpha)", "return exponents"),), (CORE,),
             "an incomplete ramp (R > P) ends below alpha: a_P is not set to alpha"),
    Mutation("top-k on the target instead of the proposal", "psmc/smc.py",
             (("cd.tempered_logits(z, exponent, top_k))(logits)  # a_m * z",
               "cd.tempered_logits(z, exponent, None))(logits)  # a_m * z"),
              ("base_lse = jax.nn.logsumexp(logits, axis=-1)  # float[N, J]",
               "base_lse = jax.nn.logsumexp(jax.vmap(lambda z: cd.truncate_top_k(z, top_k))(logits), axis=-1)")),
             (CORE, EXACT), "the proposal is untruncated and the base pmf renormalised on the top-k support"),
    Mutation("resampling by the last increment only", "psmc/smc.py",
             (("idx = resample(k_res, log_w, num)", "idx = resample(k_res, increment, num)"),), (CORE,),
             "ancestors drawn from the chunk's increment instead of the accumulated weight"),
    Mutation("log q_beta without its normaliser", "psmc/chunk_distribution.py",
             (("log_prob = jnp.sum(pick(logits, tokens) - peak[..., 0] - jnp.log(total))",
               "log_prob = jnp.sum(pick(logits, tokens) - peak[..., 0])"),), (CORE,),
             "the proposal log pmf is unnormalised (its normaliser depends on the state)"),
    Mutation("full target: rollout density over-powered", "psmc/smc.py",
             (("(a_now - 1.0) * log_t)", "a_now * log_t)"),), (CORE,),
             "T^{a_m} instead of T^{a_m - 1}: the proposal already contains T"),
    Mutation("full target: rollout density left out of the ramp score", "psmc/smc.py",
             (("_finite_or_neg_inf(log_q + log_t)", "_finite_or_neg_inf(log_q)"),), (CORE,),
             "the ramp moves q's exponent but not T's (stage target q^a T^a, README)"),
    Mutation("invalid rollout log-probability not dropped", "psmc/smc.py",
             (("return jnp.where(jnp.isnan(x) | (x == jnp.inf), -jnp.inf, x)", "return x"),),
             ("tests/psmc/test_robustness.py",), "NaN / +inf in info['log_prob'] poisons or takes over the population"),
    Mutation("ESS formula", "psmc/weights.py",
             (("jnp.exp(2.0 * lse1 - lse2)", "jnp.exp(lse1 - lse2)"),), ("tests/psmc/test_weights_resampling.py",),
             "ESS = (sum W)^2 / sum W^2 computed in the wrong units"),
    Mutation("systematic resampling without its random offset", "psmc/resampling.py",
             (("u = (jnp.arange(num) + jax.random.uniform(key, ())) / num", "u = (jnp.arange(num) + 0.5) / num"),),
             ("tests/psmc/test_weights_resampling.py",), "deterministic positions: offspring counts are biased"),
    Mutation("select_plan ignores the weights", "psmc/smc.py",
             (("jax.random.categorical(key, out.log_weights)",
               "jax.random.categorical(key, jnp.zeros_like(out.log_weights))"),), (EXACT,),
             "the executed plan is a uniformly chosen particle"),
    Mutation("proposal at temperature 1 instead of 1 / a_m", "psmc/smc.py",
             (("cd.tempered_logits(z, exponent, top_k))(logits)  # a_m * z",
               "cd.tempered_logits(z, 1.0, top_k))(logits)  # a_m * z"),), ("tests/worldmodels/test_clone_identity.py::test_one_particle_plan_law_is_decoding_at_one_over_alpha_on_a_tabular_world",),
             "the weights still correct an untempered proposal (the target is intact), but N = 1 is no longer "
             "decoding at 1 / alpha: only the exact N = 1 plan law sees it"),
    Mutation("MH proposal terms with the wrong sign", "psmc/mh.py",
             (("suffix_sum(diff(current.log_q_beta, proposed.log_q_beta))",
               "suffix_sum(diff(proposed.log_q_beta, current.log_q_beta))"),), ("tests/psmc/test_mh.py",),
             "Appendix B's q_beta ratio inverted"),
    Mutation("MH top-k ignored by the proposal", "psmc/mh.py",
             (("cd.tempered_logits(clean, inverse_temperature, top_k))",
               "cd.tempered_logits(clean, inverse_temperature, None))"),), ("tests/psmc/test_mh.py",),
             "MH proposes off the top-k support"),
    Mutation("MH treats invalid logits as uniform", "psmc/mh.py",
             (("log_q = jnp.where(valid, cd.chunk_log_prob_of_logits(clean, tokens), -jnp.inf)",
               "log_q = cd.chunk_log_prob_of_logits(clean, tokens)"),), ("tests/psmc/test_robustness.py",),
             "a plan through NaN logits keeps positive target mass"),
    Mutation("decoding multiplies the logits by T", "psmc/decoding.py",
             (("1.0 / jnp.where(greedy, 1.0, temperature))", "jnp.where(greedy, 1.0, temperature))"),),
             ("tests/psmc/test_decoding.py",), "softmax(z T) instead of softmax(z / T)"),
    Mutation("greedy decoding samples", "psmc/decoding.py",
             (("return jnp.where(greedy, argmax, sampled)", "return jnp.where(greedy, sampled, argmax)"),),
             ("tests/psmc/test_decoding.py",), "T = 0 returns a sample, T > 0 the argmax"),
)


def package_tests(m: Mutation) -> list[str]:
    """The test files of the mutated file's package (tests/psmc/ for psmc/, tests/bench/ for bench/, ...)."""
    package = m.path.split("/")[0]
    return sorted(os.path.relpath(p, ROOT) for p in glob.glob(os.path.join(ROOT, "tests", package, "**", "test_*.py"),
                                                               recursive=True))


def targets(m: Mutation) -> list[str]:
    """What ``pytest -x`` runs for a mutant: its expected tests first, then the rest of its package's tests."""
    first = list(m.tests)
    return first + [t for t in package_tests(m) if t not in first]


def digest(m: Mutation) -> str:
    """Key of a decided mutant for ``--resume``: its edits and the contents of the mutated file, of every test
    file it runs and of the shared test code (conftest, helpers). A change to any of them decides it anew."""
    files = [m.path] + sorted({t.split("::")[0] for t in targets(m)})
    files += sorted(os.path.relpath(p, ROOT) for p in glob.glob(os.path.join(ROOT, "tests", "helpers", "*.py")))
    files.append("tests/conftest.py")
    h = hashlib.sha256(json.dumps([m.path, m.edits]).encode())
    for name in files:
        with open(os.path.join(ROOT, name), "rb") as f:
            h.update(name.encode() + b"\0" + f.read())
    return h.hexdigest()[:16]


def make_copy(scratch: str) -> str:
    """A copy of the code, tests and notebooks under ``scratch``."""
    dst = os.path.join(scratch, "tree")
    for name in COPIED:
        src = os.path.join(ROOT, name)
        if os.path.isdir(src):
            shutil.copytree(src, os.path.join(dst, name), ignore=shutil.ignore_patterns("__pycache__"))
        else:
            os.makedirs(dst, exist_ok=True)
            shutil.copy2(src, os.path.join(dst, name))
    return dst


def apply(tree: str, m: Mutation) -> None:
    path = os.path.join(tree, m.path)
    with open(os.path.join(ROOT, m.path)) as f:
        text = f.read()
    for original, mutated in m.edits:
        count = text.count(original)
        if count != 1:
            raise SystemExit(f"mutation {m.name!r}: {original!r} occurs {count} times in {m.path} (expected once); "
                             "psmc/ changed: update the mutation's edit in tools/mutate.py")
        text = text.replace(original, mutated)
    with open(path, "w") as f:
        f.write(text)


def restore(tree: str, m: Mutation) -> None:
    shutil.copy2(os.path.join(ROOT, m.path), os.path.join(tree, m.path))


def pytest(tree: str, targets: list[str], timeout: float, cache: str) -> tuple[int, str, float]:
    """(exit status, output, seconds) of ``pytest -x`` on ``targets`` in the copy; status -1 on timeout.
    ``cache`` is the test cache shared by every run of this tool (the trained toy policy is trained once,
    compiled programs are reused; a mutated program has another HLO, so another cache key)."""
    env = {**os.environ, "PYTHONPATH": tree, "PSMC_TEST_CACHE": cache}
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-rfE", "-p", "no:cacheprovider", *targets]
    t0 = time.time()
    try:
        res = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return -1, "", time.time() - t0
    return res.returncode, res.stdout + res.stderr, time.time() - t0


def first_failure(output: str) -> str | None:
    found = re.search(r"^(?:FAILED|ERROR) (\S+)", output, flags=re.M)
    return found.group(1) if found else None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="results/mutate.json", help="JSON results, written as they arrive")
    parser.add_argument("--only", nargs="+", metavar="NAME", help="run only the mutants whose name contains NAME")
    parser.add_argument("--resume", action="store_true", help="keep mutants already decided in --out (same edits)")
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds per pytest run (default 1800)")
    parser.add_argument("--list", action="store_true", help="list the mutants and exit")
    args = parser.parse_args(argv)
    mutants = [m for m in MUTATIONS if not args.only or any(s in m.name for s in args.only)]
    if args.list:
        for m in mutants:
            print(f"- {m.name} ({m.path}): {m.why}")
        return 0
    out = os.path.join(ROOT, args.out) if not os.path.isabs(args.out) else args.out
    results = {}
    if args.resume and os.path.exists(out):
        known = {m.name: digest(m) for m in MUTATIONS}
        with open(out) as f:
            results = {r["name"]: r for r in json.load(f)["mutants"] if known.get(r["name"]) == r.get("digest")}
    for m in mutants:  # every edit must still apply before any time is spent
        with open(os.path.join(ROOT, m.path)) as f:
            text = f.read()
        for original, _ in m.edits:
            if text.count(original) != 1:
                raise SystemExit(f"mutation {m.name!r}: its edit no longer matches {m.path}; update tools/mutate.py")
    started = time.time()
    with tempfile.TemporaryDirectory(prefix="psmc-mutate-") as scratch:
        tree = make_copy(scratch)
        cache = os.path.join(scratch, "test-cache")
        pristine_ok: dict[str, bool] = {}
        for m in mutants:
            if m.name in results:
                print(f"[kept] {m.name}: {results[m.name]['status']}", flush=True)
                continue
            apply(tree, m)
            rc, output, seconds = pytest(tree, targets(m), args.timeout, cache)
            restore(tree, m)
            failed = first_failure(output)
            if rc == -1:
                status = "timeout"
            elif rc == 0:
                status = "survived"
            elif rc == 1 and failed:
                if failed not in pristine_ok:
                    pristine_ok[failed] = pytest(tree, [failed], args.timeout, cache)[0] == 0
                status = "caught" if pristine_ok[failed] else "failing-without-mutation"
            else:
                status = f"error (pytest exit {rc})"
            results[m.name] = {"name": m.name, "path": m.path, "why": m.why, "digest": digest(m), "status": status,
                               "caught_by": failed, "seconds": round(seconds, 1)}
            print(f"[{status}] {m.name} ({seconds:.0f} s){': ' + failed if failed else ''}", flush=True)
            os.makedirs(os.path.dirname(out), exist_ok=True)
            with open(out + ".tmp", "w") as f:
                json.dump({"mutants": list(results.values())}, f, indent=1)
            os.replace(out + ".tmp", out)
    rows = [results[m.name] for m in mutants]
    caught = sum(r["status"] == "caught" for r in rows)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"\n{caught}/{len(rows)} mutants caught in {time.time() - started:.0f} s (1-min load at the end {load:.1f})\n")
    print("| mutant | file | status | caught by | s |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['name']} | {r['path']} | {r['status']} | {r['caught_by'] or '-'} | {r['seconds']:.0f} |")
    return 0 if caught == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
