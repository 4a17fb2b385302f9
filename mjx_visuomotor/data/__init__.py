"""Demonstration storage: robomimic-style HDF5 layout, atomic writes, validation, a seeded loader.

Modules: `schema` (the layout, documented field by field, camera identity, the in-memory `Episode`), `atomic`
(crash-safe file output used across the project), `write` (`write_dataset`, `append_episodes`), `read`
(validation, reading, `find_cameras`, `dataset_summary`, `conventions`, `is_complete`), `prefetch` (background
batches), `loader` (`DemoLoader`), `export` (`export_lerobot`, imported on its own: it needs the lerobot extra). This
package imports nothing else of ours: it is storage only.
"""

from mjx_visuomotor.data.atomic import atomic_replace, write_bytes, write_text, write_with
from mjx_visuomotor.data.loader import DemoLoader
from mjx_visuomotor.data.read import (DatasetInfo, conventions, dataset_summary, find_cameras, is_complete,
                                      open_dataset, read_commands, read_episode, validate_dataset)
from mjx_visuomotor.data.schema import *  # noqa: F403 - the layout names
from mjx_visuomotor.data.schema import DatasetError, Episode
from mjx_visuomotor.data.write import append_episodes, write_dataset
