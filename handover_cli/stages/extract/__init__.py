"""`handover extract` and what joins its parts, as one package: `stage` (`extract` itself: the store written
resumably), `resume` (the sidecar of an interrupted run), `summary` (`ExtractSummary` and the store's `meta`),
`ray_runner` and `ray_connect` (`--ray`: the actors, and how Ray is reached) and `merge` (`handover merge`, the
parts of one run as one store). The batched loop it runs, which `predict` and live share, lives below the stages
in `handover_cli.perception` (`loop`, `run_settings`, `shards`); its names are re-exported here for callers.
"""

from handover_cli.perception.loop import default_modules, detect_frame, iter_extract, load_modules
from handover_cli.perception.run_settings import ExtractConfig, extract_config, profile_config
from handover_cli.stages.extract.merge import MergeSummary, merge_stores
from handover_cli.stages.extract.ray_runner import RayOptions, extract_on_ray, ray_options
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
