"""Built-in stages: thin adapters from the domain packages to the engine's registry.

Every submodule of this package is imported here, and registers its stages with
:func:`strapcal.pipeline.registry.stage` on import. A stage adapter only unpacks ``ctx``/``params``,
calls pure domain code and packs frames; the maths lives in the domain packages.
"""

from __future__ import annotations

import importlib
import pkgutil

for _mod in sorted(m.name for m in pkgutil.iter_modules(__path__)):
    if not _mod.startswith("_"):
        importlib.import_module(f"{__name__}.{_mod}")
