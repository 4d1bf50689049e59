"""The forms blocks once restated their math in, now a deprecation.

Before blockflow traced the numpy methods (:mod:`.tracer`), a block gave its
math a second time for the fast paths: ``linear_form``, ``scalar_form``,
``compiled_form``, ``guard_form``, ``diffusion_form``. They are no longer
read: the traced graph is what runs. A block class that still defines one
keeps working, with one :class:`DeprecationWarning` per class saying so.
"""

from __future__ import annotations

import warnings

from ..model.block import Block

#: The hooks that restated a block's math.
FORMS = ("linear_form", "scalar_form", "compiled_form", "guard_form", "diffusion_form")

_warned: set[type] = set()


def defined_forms(cls: type) -> list[str]:
    """The forms ``cls`` defines itself (not inherited from :class:`~blockflow.Block`)."""
    return [name for name in FORMS if getattr(cls, name, None) is not getattr(Block, name)]


def warn_forms(block) -> None:
    """One DeprecationWarning per block class that defines a form."""
    cls = type(block)
    if cls in _warned:
        return
    _warned.add(cls)
    names = defined_forms(cls)
    if names:
        warnings.warn(
            f"{cls.__name__} defines {', '.join(names)}, which blockflow no longer reads: the block's numpy "
            "methods are traced and the traced graph is what runs, on every backend. Delete "
            f"{'it' if len(names) == 1 else 'them'}; blockflow.testing.check_block(block) says whether the "
            "methods trace", DeprecationWarning, stacklevel=4)
