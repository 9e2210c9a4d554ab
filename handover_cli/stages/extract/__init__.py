"""`handover extract` and what joins its parts, as one package: `settings` (`ExtractConfig`, `extract_config`,
`profile_config`, and `Setup`, what the options resolve to for one run), `loop` (the batched loop over the
perception modules that `extract`, `predict` and live share, with the `Runner` seam), `stage` (`extract` itself:
the store written resumably), `resume` (the sidecar of an interrupted run), `summary` (`ExtractSummary` and the
store's `meta`), `ray_runner` and `ray_connect` (`--ray`: the actors, and how Ray is reached), `shards` (`--shard
K/N` and the blocks Ray actors take) and `merge` (`handover merge`, the parts of one run as one store). Callers
import from here.
"""

from handover_cli.stages.extract.loop import default_modules, detect_frame, iter_extract, load_modules
from handover_cli.stages.extract.merge import MergeSummary, merge_stores
from handover_cli.stages.extract.ray_runner import RayOptions, extract_on_ray, ray_options
from handover_cli.stages.extract.settings import ExtractConfig, extract_config, profile_config
from handover_cli.stages.extract.stage import extract
from handover_cli.stages.extract.summary import ExtractSummary

__all__ = [
    "ExtractConfig",
    "ExtractSummary",
    "MergeSummary",
    "RayOptions",
    "default_modules",
    "detect_frame",
    "extract",
    "extract_config",
    "extract_on_ray",
    "ray_options",
    "iter_extract",
    "load_modules",
    "merge_stores",
    "profile_config",
]
