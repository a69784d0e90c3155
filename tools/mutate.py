"""Mutation testing: plant each bug of a fixed list in a copy of the project, run the tests, and report
which tests catch it (``make mutate``; not part of ``make test``: it runs tests once per mutant).

Each mutant is one meaningful, realistic one-line bug (a wrong weight, a missing reweighting, a
broken genealogy, a table that pairs the wrong episodes, a resume that drops a file, ...), written as
exact source edits of the current psmc/, bench/, worldmodels/ or policies/. A mutant is applied to
a fresh copy of the project in a scratch folder (the working tree is read once, when the copy is made, and
never touched: edits made while the tool runs reach neither the mutants nor the tests; the scratch folder
shadows the editable install through PYTHONPATH), then ``pytest -x`` runs the tests expected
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
import contextlib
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
COPIED = ("psmc", "policies", "worldmodels", "bench", "tests", "tools", "examples", "notebooks", "README.md",
          "pyproject.toml")


class Mutation(NamedTuple):
    name: str
    path: str                 # the mutated file (psmc/, bench/, worldmodels/ or policies/)
    edits: tuple              # ((original, mutated), ...): each original occurs exactly once
    tests: tuple              # test files or node ids tried first (expected to catch it); then the package's tests
    why: str


CORE = "tests/psmc/test_core_examples.py"
EXACT = "tests/psmc/test_exact_agreement.py"
ADAPTIVE = "tests/psmc/test_adaptive_schedule.py"
TIMING = "tests/bench/test_executors_units_and_timing.py"
COMPARE = "tests/bench/test_compare.py"
LEARNED_DENSITY = "tests/worldmodels/test_learned.py::test_log_prob_of_a_sampled_chunk_is_the_density_of_the_realised_sample"
LEARNED_LAW = "tests/worldmodels/test_learned.py::test_sampled_futures_follow_the_model_distributions"
HOST = "tests/worldmodels/maniskill/test_world_host_batching.py"
BRIDGE = "tests/policies/test_torch_bridge.py"
BC = "tests/policies/test_bc.py"

MUTATIONS = (
    Mutation("log_score not gathered at a resampling", "psmc/smc.py",
             (("log_score[idx], jnp.zeros_like", "log_score, jnp.zeros_like"),), (CORE,),
             "the A.6 ramp reweighting after a resampling uses the wrong particles' scores"),
    Mutation("ramp reweighting skipped", "psmc/smc.py",
             (("log_w = _finite_or_neg_inf(log_w + stage_reweighting(a_now, a_next, log_score))",
               "log_w = _finite_or_neg_inf(log_w)"),), (CORE,),
             "the prefix is never moved from exponent a_m to a_{m+1} (A.6)"),
    Mutation("genealogy reads tokens before following the ancestor", "psmc/smc.py",
             (("        lineage = chunk_ancestors[lineage]\n        return lineage, chunk_tokens[lineage]",
               "        tokens_now = chunk_tokens[lineage]\n        return chunk_ancestors[lineage], tokens_now"),),
             ("tests/psmc/test_genealogy.py",), "plans are spliced from the wrong lineages"),
    Mutation("- log q_beta dropped from the increment", "psmc/smc.py",
             (("increment = a_now * log_q - log_q_beta + ", "increment = a_now * log_q + "),), (CORE,),
             "the weight forgets to divide by the proposal"),
    Mutation("evidence not reset after a resampling", "psmc/smc.py",
             (("jnp.zeros_like(log_w), jnp.log(jnp.float32(num))", "jnp.zeros_like(log_w), log_sum"),), (CORE,),
             "the next evidence increment is taken against the pre-resampling total"),
    Mutation("ESS checked off by one chunk", "psmc/schedule.py",
             (("return (m + 1) % resample_every == 0", "return m % resample_every == 0"),), (CORE, EXACT),
             "resampling checks after chunks D-1, 2D-1, ... instead of D, 2D, ..."),
    Mutation("wrong exponent at the final correction", "psmc/schedule.py",
             (("return exponents.at[horizon].set(alpha)", "return exponents"),), (CORE,),
             "an incomplete ramp (R > P) ends below alpha: a_P is not set to alpha"),
    Mutation("powers below one clamped to one", "psmc/schedule.py",
             (("alpha = jnp.asarray(alpha, dtype=jnp.result_type(float))",
               "alpha = jnp.maximum(jnp.asarray(alpha, dtype=jnp.result_type(float)), 1.0)"),),
             (f"{EXACT}::test_a_power_below_one_flattens_onto_the_exact_target",),
             "alpha in (0, 1), which the config accepts, is sampled at alpha = 1: the base policy, not pi^alpha"),
    Mutation("top-k on the target instead of the proposal", "psmc/chunk_distribution.py",
             (("sample_tokens_and_log_prob(key, tempered_logits(logits, inverse_temperature, top_k))",
               "sample_tokens_and_log_prob(key, tempered_logits(logits, inverse_temperature, None))"),
              ("base_lse = jax.nn.logsumexp(logits, axis=-1)  # float[J]",
               "base_lse = jax.nn.logsumexp(truncate_top_k(logits, top_k), axis=-1)  # float[J]")),
             (CORE, EXACT), "the proposal is untruncated and the base pmf renormalised on the top-k support"),
    Mutation("resampling by the last increment only", "psmc/smc.py",
             (("idx = RESAMPLERS[config.resampling](k_res, log_w, num)", "idx = RESAMPLERS[config.resampling](k_res, increment, num)"),), (CORE,),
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
    Mutation("adaptive schedule: conditional ESS on the weights before the chunk", "psmc/smc.py",
             (("adaptive_next_exponent(log_w, log_score, a_now", "adaptive_next_exponent(carry.log_weights, log_score, a_now"),),
             (ADAPTIVE,), "the bisection reads the weights without this chunk's increment"),
    Mutation("adaptive schedule: conditional ESS on uniform weights", "psmc/schedule.py",
             (("return conditional_ess(log_weights, stage_reweighting", "return conditional_ess(0.0 * log_weights, stage_reweighting"),),
             (ADAPTIVE,), "the ESS of the increments alone, as if the population had just been resampled"),
    Mutation("adaptive schedule: bisection keeps the infeasible end", "psmc/schedule.py",
             (("return jnp.where(ok, mid, low), jnp.where(ok, high, mid)", "return jnp.where(ok, low, mid), jnp.where(ok, mid, high)"),),
             (ADAPTIVE,), "the bracket moves the wrong way: the exponent no longer keeps the target"),
    Mutation("adaptive schedule: no final correction to alpha", "psmc/smc.py",
             (("a_next = jnp.where(stage.last, alpha, adaptive_next_exponent(", "a_next = jnp.where(False, alpha, adaptive_next_exponent("),),
             (ADAPTIVE,), "the last stage stays at the adaptive exponent: the target is not the alpha power"),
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
             (("cd.propose_tokens(k, z, exponent, top_k))(", "cd.propose_tokens(k, z, 1.0, top_k))("),), ("tests/worldmodels/test_clone_identity.py::test_one_particle_plan_law_is_decoding_at_one_over_alpha_on_a_tabular_world",),
             "the weights still correct an untempered proposal (the target is intact), but N = 1 is no longer "
             "decoding at 1 / alpha: only the exact N = 1 plan law sees it"),
    Mutation("MH proposal terms with the wrong sign", "psmc/mh.py",
             (("suffix_sum(diff(current.log_q_beta, proposed.log_q_beta))",
               "suffix_sum(diff(proposed.log_q_beta, current.log_q_beta))"),), ("tests/psmc/test_mh.py",),
             "Appendix B's q_beta ratio inverted"),
    Mutation("MH top-k ignored by the proposal", "psmc/mh.py",
             (("cd.propose_tokens(k_tok, logits, inverse_temperature, top_k)",
               "cd.propose_tokens(k_tok, logits, inverse_temperature, None)"),), ("tests/psmc/test_mh.py",),
             "MH proposes off the top-k support"),
    Mutation("invalid logits keep their log q (MH)", "psmc/chunk_distribution.py",
             (("log_q = jnp.where(valid, jnp.sum(pick(logits, tokens) - base_lse), -jnp.inf)",
               "log_q = jnp.sum(pick(logits, tokens) - base_lse)"),), ("tests/psmc/test_robustness.py",),
             "a chunk through NaN / +inf logits is not given log q = -inf: MH's ratio turns NaN instead of "
             "rejecting the invalid plan"),
    Mutation("decoding multiplies the logits by T", "psmc/decoding.py",
             (("1.0 / jnp.where(greedy, 1.0, temperature))", "jnp.where(greedy, 1.0, temperature))"),),
             ("tests/psmc/test_decoding.py",), "softmax(z T) instead of softmax(z / T)"),
    Mutation("greedy decoding samples", "psmc/decoding.py",
             (("return jnp.where(greedy, argmax, sampled)", "return jnp.where(greedy, sampled, argmax)"),),
             ("tests/psmc/test_decoding.py",), "T = 0 returns a sample, T > 0 the argmax"),

    # -- bench/ ------------------------------------------------------------------------------------
    Mutation("timing: a batch's wall clock shared by its size, not its episodes", "bench/report.py",
             (('/ int(record["batch"]["episodes"])', '/ int(record["batch"]["size"])'),),
             (f"{TIMING}::test_timing_rows_are_the_mean_wall_clock_and_the_batch_share_per_episode",),
             "padded batches: seconds per batched episode (throughput, speed-up) too low"),
    Mutation("units: latency subset boundary off by one", "bench/executors.py",
             (("for e in es if e < cut})", "for e in es if e <= cut})"),),
             (f"{TIMING}::test_batched_units_split_latency_subset_batches_and_the_check_slot",),
             "episode latency_episodes runs serially and again in a batch (written twice: refused)"),
    Mutation("units: a serial unit reruns finished episodes", "bench/executors.py",
             (("for m in exp.methods if e in by_method[m])", "for m in exp.methods)"),),
             (f"{TIMING}::test_serial_units_hold_every_pending_episode_once_in_index_order",),
             "a resume runs every method of a pending episode index, also those already on disk"),
    Mutation("perf: ratio of medians instead of the median of per-round ratios", "bench/perf/timing.py",
             (("return float(statistics.median([a / b for a, b in zip(num, den)]))",
               "return median(num) / median(den)"),),
             ("tests/bench/perf/test_timing_and_rows.py::test_median_ratio_is_the_median_of_per_round_ratios",),
             "interleaved rounds no longer cancel a load spike that hits one round"),
    Mutation("perf: extra time per chunk not divided by the horizon", "bench/perf/report.py",
             (("(s['median_s'] - t_lim) / r['horizon'] * 1e3", "(s['median_s'] - t_lim) * 1e3"),),
             ("tests/bench/perf/test_timing_and_rows.py::test_limit_table_rows_are_ratios_and_extra_milliseconds_per_chunk",),
             "the limit table's 'extra ms per chunk' is the extra per plan"),
    Mutation("compare: Success@end column shows Success@once", "bench/compare.py",
             (('_value(e.get("success_at_end"), 3)', '_value(e.get("success_once"), 3)'),),
             (f"{COMPARE}::test_compare_tables_print_the_run_values_costs_and_differences_of_a_hand_built_summary",),
             "a wrong field in the values table"),
    Mutation("compare: cost row shows the training latency", "bench/compare.py",
             (('lat = (s.ood_average.get(m) or {}).get("latency")',
               'lat = (s.axes[next(iter(s.axes))].get(m) or {}).get("latency")'),),
             (f"{COMPARE}::test_compare_tables_print_the_run_values_costs_and_differences_of_a_hand_built_summary",),
             "the cost of a run read from its first axis instead of the OOD average"),
    Mutation("compare: per-setting differences read from the axes", "bench/compare.py",
             (('diffs = (summary.differences or {}).get("settings", {})',
               'diffs = (summary.differences or {}).get("axes", {})'),),
             (f"{COMPARE}::test_compare_tables_print_the_run_values_costs_and_differences_of_a_hand_built_summary",),
             "--per-setting prints a dash (or an axis value) for every setting's difference"),
    Mutation("compare: --per-setting not passed on with --across", "bench/compare.py",
             (("args.splits, per_setting=args.per_setting)", "args.splits)"),),
             (f"{COMPARE}::test_across_per_setting_pairs_each_setting_on_its_own",),
             "`bench compare A B --across psmc --per-setting M` prints no per-setting table, silently"),
    Mutation("compare: --per-setting ignores --splits", "bench/compare.py",
             (("for split in (splits or summary.split_keys())", "for split in summary.split_keys()"),),
             (f"{COMPARE}::test_compare_tables_print_the_run_values_costs_and_differences_of_a_hand_built_summary",),
             "`bench compare A --splits training --per-setting M` lists every setting, not the training axis's"),
    Mutation("store: a shared lock", "bench/store.py",
             (("fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)", "fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)"),),
             ("tests/bench/test_store.py::test_lock_refuses_a_live_writer_and_takes_over_a_dead_one",),
             "two processes write one run folder at once: each takes a shared lock"),
    Mutation("cli: a dead --ray-address probed only by the executor", "bench/options.py",
             (("        probe_ray_cluster(parser, args.ray_address)\n", "        pass\n"),),
             ("tests/bench/test_ray.py::test_an_address_where_no_cluster_listens_fails_fast_and_names_it",),
             "a --ray-address where no cluster answers is refused only after the policy is trained (minutes)"),
    Mutation("ray cluster: the RAY_ADDRESS variable not probed", "worldmodels/ray_cluster.py",
             (('    if variable and address in (None, "auto"):', '    if False and address in (None, "auto"):'),),
             ("tests/worldmodels/test_ray_cluster.py::test_the_cluster_to_join_is_the_address_else_the_ray_address_variable",),
             "ray.init() joins a dead RAY_ADDRESS and retries it for minutes"),
    Mutation("ray cluster: num_cpus dropped for a local cluster", "worldmodels/ray_cluster.py",
             (('    ray.init(address="local", num_cpus=num_cpus, **kwargs)',
               '    ray.init(address="local", **kwargs)'),),
             ("tests/bench/test_ray.py::test_a_cluster_without_a_cpu_is_refused_at_once_naming_it",),
             "a cluster started with address=\"local\" or None takes every CPU of the machine, whatever num_cpus says"),
    Mutation("ray cluster: no address left to ray.init's own lookup", "worldmodels/ray_cluster.py",
             (('    ray.init(address="local", num_cpus=num_cpus, **kwargs)',
               "    ray.init(num_cpus=num_cpus, **kwargs)"),),
             ("tests/bench/test_ray.py::test_a_cluster_without_a_cpu_is_refused_at_once_naming_it",),
             "without an address ray.init() joins the address file of a dead `ray start` head and retries it for minutes"),
    Mutation("ray cluster: 'auto' left to Ray unprobed", "worldmodels/ray_cluster.py",
             (('    return found_by_ray(chosen[1]) if chosen[0] == "auto" else chosen', "    return chosen"),),
             ("tests/worldmodels/test_ray_cluster.py::"
              "test_auto_is_the_cluster_ray_finds_and_a_dead_heads_address_is_refused_at_once_naming_it",),
             "--ray-address auto joins the address file of a dead `ray start` head and retries it for minutes"),
    Mutation("ray cluster: the cluster to join looked up before the one initialised here", "worldmodels/ray_cluster.py",
             (("    ray = import_ray()\n    if ray.is_initialized():",
               "    ray = import_ray()\n    cluster_to_join(address)\n    if ray.is_initialized():"),),
             ("tests/bench/test_ray.py::test_auto_uses_the_cluster_initialised_in_this_process",),
             "ensure_ray(\"auto\") in a process on a Ray Client cluster fails: the lookup finds no head on this machine"),
    Mutation("cli: a run's options parsed plainly", "bench/__main__.py",
             (("args = subparser.parse_intermixed_args(", "args = subparser.parse_args("),),
             (f"{COMPARE}::test_across_pairs_one_method_episode_by_episode_between_runs",),
             "`bench compare A --across psmc B` is refused: argparse stops the folders at --across"),
    Mutation("store: a corrupt episode counted as finished", "bench/store.py",
             ((r'if re.fullmatch(r"\d+\.json", name)}', r'if re.match(r"\d+\.json", name)}'),),
             ("tests/bench/test_store.py::test_a_corrupt_episode_file_is_set_aside_and_counts_as_pending",),
             "00001.json.corrupt counts as episode 1: a resume never reruns it, the report silently lacks it"),
    Mutation("bootstrap: the whole missing mass cut from each tail", "bench/bootstrap.py",
             (("tail = 100.0 * (1.0 - level) / 2.0", "tail = 100.0 * (1.0 - level)"),),
             ("tests/bench/test_bootstrap.py::test_percentile_interval_cuts_half_the_missing_mass_from_each_tail",),
             "a 90% interval printed as the 95% one"),
    Mutation("summary: OOD episode count includes the training setting", "bench/summary.py",
             (("ood_settings = settings_of_split(axis_settings, OOD_AVERAGE)",
               "ood_settings = [s for a in axis_settings for s in axis_settings[a]]"),),
             ("tests/bench/test_metrics.py::test_axis_and_ood_estimates_count_the_episodes_of_their_settings",),
             "summary.json's n of the OOD average counts the in-distribution episodes"),
    Mutation("summary: each method resampled with its own draws (unpaired)", "bench/summary.py",
             (('idx = draws[arr["episode"].size]', 'idx = resample_indices(rng, arr["episode"].size, num_resamples)'),),
             ("tests/bench/test_bootstrap.py::test_methods_are_resampled_with_the_same_episodes",),
             "common random numbers lost: paired comparisons and latency ratios get unpaired intervals"),
    Mutation("summary: paired difference against the baseline's point value", "bench/summary.py",
             (("by_method[m][k][1] - by_method[baseline][k][1])", "by_method[m][k][1] - by_method[baseline][k][0])"),),
             ("tests/bench/test_tables.py::test_paired_differences_to_the_baseline",),
             "the difference's interval ignores the baseline's sampling noise (not paired)"),
    Mutation("tables: the best compared at full precision", "bench/tables.py",
             (("printed = [(i, float(format_value(metric, e.value)))", "printed = [(i, e.value)"),),
             ("tests/bench/test_tables.py::test_best_is_bold_for_every_method_tied_at_the_printed_precision",),
             "of two methods printed alike only one is bold"),
    Mutation("metrics: actions exclude the first successful step", "bench/metrics.py",
             (('"actions": int(hits[0] + 1) if hits.size else horizon', '"actions": int(hits[0]) if hits.size else horizon'),),
             ("tests/bench/test_metrics.py",), "off by one: a first success at step t counts t actions"),
    Mutation("resume: pending episodes counted from the number on disk", "bench/experiment.py",
             (("pending = {(s, m): [e for e in range(exp.episodes) if e not in store.finished(s, m)]",
               "pending = {(s, m): list(range(len(store.finished(s, m)), exp.episodes))"),),
             ("tests/bench/test_runner.py::test_resume_runs_exactly_the_missing_episodes_of_a_cell_with_holes",),
             "right while the finished episodes are a prefix; with holes it skips some and repeats others"),
    Mutation("report header: chunks per episode rounded down", "bench/report.py",
             (('chunk_text = f" ({-(-horizon // chunk_len)} chunks of {chunk_len})"',
               'chunk_text = f" ({horizon // chunk_len} chunks of {chunk_len})"'),),
             ("tests/bench/test_runner.py::test_report_header_states_scale_methods_and_chunks_by_hand",),
             "an episode whose last chunk is partial is reported one chunk short"),
    Mutation("runner: replans one chunk late", "bench/runner.py",
             (("if plan is None or used >= min(replan_every, plan.shape[0]):",
               "if plan is None or used > min(replan_every, plan.shape[0]):"),),
             ("tests/bench/test_runner.py::test_run_episode_replans_at_the_interval_and_averages_the_diagnostics",),
             "replan_every = R executes R + 1 chunks of each plan"),
    Mutation("runner: diagnostics summed over the plans", "bench/runner.py",
             (('"diagnostics": {k: v / plans for k, v in diag_sums.items()},', '"diagnostics": dict(diag_sums),'),),
             ("tests/bench/test_runner.py::test_run_episode_replans_at_the_interval_and_averages_the_diagnostics",),
             "the report's min ESS / N, resamplings, acceptance rate are per episode, not per plan"),
    Mutation("sweep: propagations per plan count the particles only", "bench/sweep.py",
             (('per_plan = int(spec["num_particles"]) * int(spec["horizon"])', 'per_plan = int(spec["num_particles"])'),),
             ("tests/bench/test_sweep.py::test_planner_cost_is_propagations_and_seconds_per_episode_by_hand",),
             "the sweep's cost axis is P times too small"),
    # -- worldmodels/ ------------------------------------------------------------------------------
    Mutation("quality: P(real | imagined) averaged over settings", "worldmodels/learned/quality.py",
             (('"real_given_imagined": both / n_img if n_img else None},',
               '"real_given_imagined": avg("plans", "real_given_imagined") if n_img else None},'),),
             ("tests/worldmodels/test_learned.py::test_setting_averaged_quality_pools_real_given_imagined_over_the_plans",),
             "a setting with 2 imagined successes weighs as much as one with 6"),
    Mutation("quality: target error read at object slot 0", "worldmodels/learned/quality.py",
             (("inner.target_obj[..., None, None]", "jnp.zeros_like(inner.target_obj)[..., None, None]"),),
             ("tests/worldmodels/test_learned.py::test_one_chunk_errors_are_read_at_the_instructed_target_slot",),
             "multi-object settings report the error of the wrong object"),
    Mutation("learned: holder log-probability read one slot off", "worldmodels/learned/model.py",
             (("jax.nn.log_softmax(one.holder_logits)[holder_index]", "jax.nn.log_softmax(one.holder_logits)[holder]"),),
             (LEARNED_DENSITY,), "log_prob of 'nobody holds' is read at the last object slot"),
    Mutation("learned: Gaussian log density adds log std", "worldmodels/learned/model.py",
             (("- 0.5 * jnp.log(2 * jnp.pi) - log_std, axis=-1)", "- 0.5 * jnp.log(2 * jnp.pi) + log_std, axis=-1)"),),
             (LEARNED_DENSITY,), "a wrong sign in a log density (full target in the learned model)"),
    Mutation("learned: a moved object's Bernoulli term with the wrong sign", "worldmodels/learned/model.py",
             (("log_move = jax.nn.log_sigmoid(-two.stay_logit)", "log_move = jax.nn.log_sigmoid(two.stay_logit)"),),
             (LEARNED_DENSITY,), "log P(moves) = log sigmoid(+logit) = log P(stays)"),
    Mutation("learned: object density without its scale", "worldmodels/learned/model.py",
             (("two.obj_log_std + jnp.log(params.obj_scale)", "two.obj_log_std"),),
             (LEARNED_DENSITY,), "the objects' density in scaled units, not in table units"),
    Mutation("learned: held object carried by the gripper before the chunk", "worldmodels/learned/model.py",
             (("object_base(state, holder, gripper)", "object_base(state, holder, state.gripper)"),),
             (LEARNED_DENSITY,), "an imagined carried object lags one chunk behind the imagined gripper"),
    Mutation("learned: stay draw compared with the move probability", "worldmodels/learned/model.py",
             (("(jnp.log(u_stay) < log_stay)", "(jnp.log(u_stay) < log_move)"),),
             (LEARNED_LAW,), "objects stay put with probability 1 - p: the log_prob still matches the outcome, "
                             "only the sampled law shows it"),
    Mutation("learned: success flags drawn as sigmoid < u", "worldmodels/learned/model.py",
             (("success = jax.nn.sigmoid(success_logits(params, state, actions, holder, obj_pos)) > u",
               "success = jax.nn.sigmoid(success_logits(params, state, actions, holder, obj_pos)) < u"),),
             (LEARNED_LAW,), "imagined success with probability 1 - p"),
    Mutation("maniskill world: noise log density adds log std", "worldmodels/maniskill/world.py",
             (("- jnp.log(safe_std) - 0.5 * jnp.log(2 * jnp.pi)),", "+ jnp.log(safe_std) - 0.5 * jnp.log(2 * jnp.pi)),"),),
             (f"{HOST}::test_log_prob_is_the_gaussian_density_of_the_executed_noise",),
             "a wrong sign in the action-noise log density (full target on ManiSkill)"),
    Mutation("maniskill world: noise reported but not executed", "worldmodels/maniskill/world.py",
             (("args = [state.physics, state.controller, state.elapsed, state.task, actions + xi]",
               "args = [state.physics, state.controller, state.elapsed, state.task, actions]"),),
             (f"{HOST}::test_log_prob_is_the_gaussian_density_of_the_executed_noise",),
             "log_prob of a noise the simulator never saw"),
    Mutation("bridge worlds: unbatched leaves not broadcast to the batch", "worldmodels/executors.py",
             (("flat.append(np.broadcast_to(a, bshape + core).reshape((n,) + core))", "flat.append(a.reshape((-1,) + core))"),),
             (f"{HOST}::test_unbatched_leaves_are_broadcast_to_every_particle",),
             "a state shared by all particles (unbatched leaves) reaches the host once, not once per particle"),
    # -- policies/ ---------------------------------------------------------------------------------
    Mutation("torch bridge: batch shape read from the front of the observation", "policies/torch_bridge.py",
             (("batch_shape = tuple(first.shape[:first.ndim - core_ndims[0]])", "batch_shape = tuple(first.shape[:core_ndims[0]])"),),
             (f"{BRIDGE}::test_observations_of_rank_three_keep_their_layout_and_batch_order",),
             "right for vector observations only; an image batch is cut at the wrong axis"),
    Mutation("torch bridge: observation flattened to one feature vector", "policies/torch_bridge.py",
             (("flat.append(t.reshape((n,) + tuple(t.shape[t.ndim - core:])))", "flat.append(t.reshape(n, -1))"),),
             (f"{BRIDGE}::test_observations_of_rank_three_keep_their_layout_and_batch_order",),
             "the module receives [n, H * W * C] instead of [n, H, W, C]"),
    Mutation("torch bridge: every leaf given the first leaf's rank", "policies/torch_bridge.py",
             (("for leaf, core in zip(leaves, core_ndims):", "for leaf, core in zip(leaves, [core_ndims[0]] * len(leaves)):"),),
             (f"{BRIDGE}::test_a_pytree_observation_of_mixed_ranks_reaches_the_module_leaf_by_leaf",),
             "a dict observation of an image and a state vector is mis-batched"),
    Mutation("binned: tokens of one chunk keep its step axis", "policies/binned.py",
             (("return tok.reshape(*tok.shape[:-2], -1)", "return tok.reshape(tok.shape[0], -1)"),),
             (f"{BC}::test_tokens_and_actions_of_any_leading_rank_follow_the_slot_order_by_hand",),
             "right for a batch [E, K, d] only: one chunk [K, d] encodes to [K, d], a [2, 3] batch to [2, 3 * J]"),
    Mutation("binned: slots in dimension-major order", "policies/binned.py",
             (("c = c.reshape(*c.shape[:-1], -1, d)", "c = jnp.swapaxes(c.reshape(*c.shape[:-1], d, -1), -1, -2)"),),
             (f"{BC}::test_tokens_and_actions_of_any_leading_rank_follow_the_slot_order_by_hand",),
             "slot j decoded as dimension j // K of step j % K instead of step j // d, dimension j % d"),
    Mutation("openvla: tiny model's first action position off by one", "policies/openvla.py",
             (("self.first_action_position = 1 + num_patches + prompt_len", "self.first_action_position = num_patches + prompt_len"),),
             ("tests/policies/test_openvla.py::test_tiny_openvla_reads_the_rows_before_the_last_56_positions_of_its_sequence",),
             "the logits of the last prompt token read as the first action token's (<BOS> not counted)"),
    Mutation("openvla: action logits read at the action positions", "policies/openvla.py",
             (("start = int(first_action_position) - 1", "start = int(first_action_position)"),),
             ("tests/policies/test_openvla.py::test_action_logits_reads_the_position_before_each_action_token_and_the_action_ids",),
             "a token position shifted by one: row t predicts token t + 1"),
    Mutation("openvla: bins decoded without the reversal", "policies/openvla.py",
             (("idx = jnp.clip(num_bins - jnp.asarray(bins, jnp.int32) - 1, 0, num_bins - 2)",
               "idx = jnp.clip(jnp.asarray(bins, jnp.int32) - 1, 0, num_bins - 2)"),),
             ("tests/policies/test_openvla.py::test_bin_order_and_extremes_follow_openvla",),
             "a higher bin decodes to a higher action value (OpenVLA: lower)"),
)

# The bugs docs/testing.md listed as "planted by hand" before this tool reached outside psmc/: now
# re-planted on every run of the tool.
TOY = "tests/worldmodels/test_toy_world.py"
PLANTED_BY_HAND = (
    Mutation("toy world: grasp log-probability without its distance term", "worldmodels/toy.py",
             (("jnp.where(got, log_p, jnp.log1p(-jnp.exp(log_p)))",
               "jnp.where(got, jnp.log(self.grasp_p_max), jnp.log1p(-jnp.exp(log_p)))"),),
             (f"{TOY}::test_grasp_log_prob_is_the_bernoulli_of_the_realised_outcome",),
             "a successful grasp's log-probability ignores the gripper-object distance"),
    Mutation("toy world: slip outcomes' log-probabilities swapped", "worldmodels/toy.py",
             (("jnp.where(slip, jnp.log(p_slip), jnp.log1p(-p_slip))",
               "jnp.where(slip, jnp.log1p(-p_slip), jnp.log(p_slip))"),),
             (f"{TOY}::test_slip_log_prob_is_the_bernoulli_of_the_realised_outcome",),
             "a slip is scored as a hold and a hold as a slip"),
    Mutation("toy world: reposition density dropped", "worldmodels/toy.py",
             (("lp = jnp.where(do_rep, -jnp.log(4.0 * OBJ_HALF[0] * OBJ_HALF[1]), 0.0)",
               "lp = jnp.where(do_rep, 0.0, 0.0)"),),
             (f"{TOY}::test_reposition_log_prob_is_the_uniform_density_once",),
             "the uniform density of the mid-episode reposition target is missing from log_prob"),
    Mutation("toy world: motion density without log sigma", "worldmodels/toy.py",
             (("- 0.5 * jnp.log(2 * jnp.pi) - jnp.log(self.sigma_motion))", "- 0.5 * jnp.log(2 * jnp.pi))"),),
             (f"{TOY}::test_motion_log_prob_is_gaussian_density_of_realised_noise",),
             "the Gaussian motion density forgets its -log sigma"),
    Mutation("store: a plain write instead of the atomic one", "policies/atomic.py",
             (('tmp = os.path.join(folder, f".{os.path.basename(path)}.tmp{os.getpid()}")', "tmp = path"),),
             ("tests/bench/test_crash.py::test_sigkilled_writer_leaves_a_whole_json_and_no_counted_temporary",),
             "a crash inside json.dump leaves a truncated episode or config file"),
    Mutation("summary: the same bootstrap draws for every setting", "bench/summary.py",
             (("rng = np.random.default_rng(_setting_seed(seed, setting))",
               'rng = np.random.default_rng(_setting_seed(seed, "all"))'),),
             ("tests/bench/test_bootstrap.py::test_settings_are_resampled_independently",),
             "the strata are tied: axis and OOD intervals come out too wide or too narrow"),
    Mutation("resume: episode keys offset by the first pending index", "bench/episodes.py",
             (("        keys = episode_keys(exp.seed, setting, e, chunks)",
               "        keys = episode_keys(exp.seed, setting, e - min(i for m in exp.methods for i in pending.get(m, ())),"
               " chunks)"),),
             ("tests/bench/test_crash.py::test_sigkilled_bench_toy_resumes_without_loss_or_repeat",),
             "a resumed run gives its missing episodes another episode's keys (common random numbers broken)"),
    Mutation("clone: the resampled world model in place of the clone", "worldmodels/clone.py",
             (('    if world_model == "clone":\n        return env\n',
               '    if world_model == "clone":\n        return ResampledWorld(env.world)\n'),),
             ("tests/worldmodels/test_clone.py", "tests/worldmodels/test_clone_identity.py"),
             "the planner imagines fresh noise where the paper's setting is an exact clone"),
)
MUTATIONS = MUTATIONS + PLANTED_BY_HAND


def package_tests(m: Mutation, root: str = ROOT) -> list[str]:
    """The test files under ``root`` of the mutated file's package (tests/psmc/ for psmc/, tests/bench/ for
    bench/, ...)."""
    package = m.path.split("/")[0]
    return sorted(os.path.relpath(p, root) for p in glob.glob(os.path.join(root, "tests", package, "**", "test_*.py"),
                                                               recursive=True))


def targets(m: Mutation, root: str = ROOT) -> list[str]:
    """What ``pytest -x`` runs for a mutant: its expected tests first, then the rest of its package's tests
    (those of ``root``: the copy the tool made, so a test file added to the checkout meanwhile is not named)."""
    first = list(m.tests)
    return first + [t for t in package_tests(m, root) if t not in first]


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


@contextlib.contextmanager
def planted(tree: str, m: Mutation):
    """``m`` planted in the copy ``tree`` for the block, the file's own text back after it. The copy, not the
    working tree, is read: the working tree may change while the tool runs."""
    path = os.path.join(tree, m.path)
    with open(path) as f:
        pristine = f.read()
    text = pristine
    for original, mutated in m.edits:
        count = text.count(original)
        if count != 1:
            raise SystemExit(f"mutation {m.name!r}: {original!r} occurs {count} times in {m.path} (expected once); "
                             "the code changed: update the mutation's edit in tools/mutate.py")
        text = text.replace(original, mutated)
    with open(path, "w") as f:
        f.write(text)
    try:
        yield
    finally:
        with open(path, "w") as f:
            f.write(pristine)


def pytest(tree: str, targets: list[str], timeout: float, cache: str) -> tuple[int, str, float]:
    """(exit status, output, seconds) of ``pytest -x`` on ``targets`` in the copy; status -1 on timeout.
    ``cache`` is the test cache shared by every run of this tool (the trained toy policy is trained once,
    compiled programs are reused; a mutated program has another HLO, so another cache key)."""
    env = {**os.environ, "PYTHONPATH": tree, "PSMC_TEST_CACHE": cache}
    # --keep-duplicates: a node id of a file that is also listed whole (its package's tests) stays where it
    # is; without it pytest merges the two and runs the node id in the file's (alphabetical) place
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-rfE", "-p", "no:cacheprovider", "--keep-duplicates", *targets]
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
    known = {m.name: digest(m) for m in MUTATIONS}  # of the code as it is now, which the copy below holds
    if args.resume and os.path.exists(out):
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
            with planted(tree, m):
                rc, output, seconds = pytest(tree, targets(m, tree), args.timeout, cache)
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
                print(output[-3000:], file=sys.stderr, flush=True)  # why pytest could not run (a usage error, ...)
            results[m.name] = {"name": m.name, "path": m.path, "why": m.why, "digest": known[m.name], "status": status,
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
