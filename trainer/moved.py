"""Old import paths of the trainer's modules, from before they moved into rooms (issue 31).

User code written against the flat layout (`from trainer.fit import Trainer`,
`import trainer.metrics`) keeps working: `install()` (run by `import trainer`) puts a finder on
`sys.meta_path` that answers each old dotted name in `MOVED` with the module that now holds its
code, the same module object, so classes and functions compare identical. Two old names became
packages, `trainer.model` and `trainer.export`; their `__init__` resolves the old attributes
lazily through `OLD_ATTRS`. No stored file names a module path (checkpoints are safetensors or
plain state_dicts, ONNX metadata holds the model's configuration, configs name data and weights),
so nothing on disk depends on this table. New code and the tests use the new paths.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys

MOVED = {
    "trainer.dinov2": "trainer.model.dinov2",
    "trainer.dpt": "trainer.model.dpt",
    "trainer.sape": "trainer.model.sape",
    "trainer.pos_embed": "trainer.model.pos_embed",
    "trainer.preprocess": "trainer.model.preprocess",
    "trainer.alignment": "trainer.model.alignment",
    "trainer.checkpoint": "trainer.model.checkpoint",
    "trainer.config": "trainer.run.config",
    "trainer.run_guard": "trainer.run.guard",
    "trainer.train_state": "trainer.run.state",
    "trainer.resolve": "trainer.run.resolve",
    "trainer.runtime": "trainer.run.runtime",
    "trainer.depth_io": "trainer.data.depth_io",
    "trainer.fit": "trainer.training.fit",
    "trainer.losses": "trainer.training.losses",
    "trainer.logging_utils": "trainer.training.logging_utils",
    "trainer.defaults": "trainer.training.defaults",
    "trainer.evaluate": "trainer.scoring.score",
    "trainer.metrics": "trainer.scoring.metrics",
    "trainer.package_metrics": "trainer.scoring.package_metrics",
    "trainer.holdout": "trainer.evaluation.holdout",
    "trainer.onnx_graph": "trainer.export.onnx_graph",
    "trainer.bag_out": "trainer.export.bag_out",
    "trainer.predict": "trainer.commands.predict",
    "trainer.import_data": "trainer.commands.import_data",
}
# the old modules that are packages now: their old attributes and where they live
OLD_ATTRS = {
    "trainer.model": "trainer.model.any2full",
    "trainer.export": "trainer.export.official",
}


class _MovedFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def find_spec(self, fullname, path=None, target=None):
        return importlib.util.spec_from_loader(fullname, self) if fullname in MOVED else None

    def create_module(self, spec):
        return importlib.import_module(MOVED[spec.name])

    def exec_module(self, module):  # the new module is already executed
        pass


def old_attr(package: str, name: str):
    """`package`'s old module attribute `name` (for a package's `__getattr__`)."""
    target = importlib.import_module(OLD_ATTRS[package])
    try:
        return getattr(target, name)
    except AttributeError:
        raise AttributeError(f"module {package!r} has no attribute {name!r}") from None


def install() -> None:
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedFinder())
