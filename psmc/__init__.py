"""psmc: training-free, policy-only power sampling for chunked VLA policies (pure JAX).

Public API (API.md): ``PowerSMCConfig``, ``power_smc``, ``SMCOutput``, ``select_plan``,
``MHConfig``, ``mh_plan``, ``MHOutput``, ``sample_chunk``, ``ess``, ``systematic_resample``;
``psmc.smc.init`` / ``psmc.smc.step`` / ``psmc.smc.stage`` run Power-SMC one chunk at a time;
``psmc.exact`` is the enumeration oracle for small tabular problems; ``psmc.sharding`` runs
``power_smc`` with its particle axis sharded over a device mesh (multi-device planning).
"""
from psmc import exact
from psmc.chunk_distribution import log_power_normalizer, truncate_top_k
from psmc.config import MHConfig, PowerSMCConfig
from psmc.decoding import sample_chunk
from psmc.mh import MHOutput, MHState, mh_plan
from psmc.protocols import ChunkPolicy, WorldModel
from psmc.resampling import multinomial_resample, stratified_resample, systematic_resample
from psmc.schedule import chunk_exponents
from psmc.smc import ChunkInfo, SMCOutput, SMCState, Stage, power_smc, select_index, select_plan
from psmc.weights import ess, log_evidence_increment, log_mean_exp, normalize
from psmc import sharding  # noqa: E402  (after smc: it wraps power_smc)

__all__ = [
    "ChunkInfo", "ChunkPolicy", "MHConfig", "MHOutput", "MHState", "PowerSMCConfig", "SMCOutput",
    "SMCState", "Stage", "WorldModel", "chunk_exponents", "ess", "exact", "log_evidence_increment",
    "log_mean_exp", "log_power_normalizer", "mh_plan", "multinomial_resample", "normalize",
    "power_smc", "sample_chunk", "select_index", "select_plan", "stratified_resample",
    "systematic_resample", "truncate_top_k",
]
