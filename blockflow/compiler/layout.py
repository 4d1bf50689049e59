"""Hierarchical names <-> slices of the flat state vector.

The states of a compiled diagram lie in one vector, block after block in
insertion order (depth first through subsystems), and inside a block in the
order its states were declared. Element ``i`` of state ``x`` of block
``feedback_loop.plant`` is labelled ``"feedback_loop.plant.x[i]"``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..errors import BlockflowError


@dataclass(frozen=True)
class StateLayout:
    """Where every block's states lie in the flat state vector.

    The fields are the constructor's parameters and the attributes of the
    same name; :meth:`build` makes a layout from the flattened blocks.

    Parameters
    ----------
    labels : tuple of str
        One label per element, ``"block.state[i]"``.
    blocks : dict
        Leaf block path -> slice of all its states (empty slices included).
    states : dict
        ``"block.state"`` -> slice of that state.
    """

    labels: tuple[str, ...]
    blocks: dict[str, slice]
    states: dict[str, slice]
    _index: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_index", {label: i for i, label in enumerate(self.labels)})

    @classmethod
    def build(cls, leaves) -> StateLayout:
        """Lay out ``leaves``, a sequence of ``(path, block)`` in order.

        Parameters
        ----------
        leaves : iterable of (str, Block)
            The flattened blocks with their hierarchical paths, in state order.

        Returns
        -------
        StateLayout
        """
        labels: list[str] = []
        blocks: dict[str, slice] = {}
        states: dict[str, slice] = {}
        offset = 0
        for path, block in leaves:
            blocks[path] = slice(offset, offset + block.n_states)
            for state in block.states.values():
                states[f"{path}.{state.name}"] = slice(offset + state.offset, offset + state.offset + state.size)
            labels.extend(f"{path}.{label}" for label in block.state_labels)
            offset += block.n_states
        return cls(tuple(labels), blocks, states)

    @property
    def n(self) -> int:
        """Length of the state vector."""
        return len(self.labels)

    def index(self, label: str) -> int:
        """Position of one element, e.g. ``index("plant.x[2]")``.

        Parameters
        ----------
        label : str
            A state element label, ``"block.state[i]"``.

        Returns
        -------
        int
        """
        _check_name(label)
        if label not in self._index:
            raise BlockflowError(f"no state element {label!r}; {self._hint()}")
        return self._index[label]

    def slice(self, name: str) -> slice:
        """Slice of the state vector for a name.

        Parameters
        ----------
        name : str
            A state element label, a state (``"adapter.theta"``), a block
            (``"adapter"``) or a subsystem (``"feedback_loop"``, all its states).

        Returns
        -------
        slice

        Raises
        ------
        BlockflowError
            If no block, subsystem or state has that name.
        """
        _check_name(name)
        if name in self.states:
            return self.states[name]
        if name in self.blocks:
            return self.blocks[name]
        if name in self._index:
            i = self._index[name]
            return slice(i, i + 1)
        prefix = name + "."
        inside = [sl for path, sl in self.blocks.items() if path.startswith(prefix)]
        if inside:
            # Depth-first insertion order keeps a subsystem's states contiguous.
            return slice(inside[0].start, inside[-1].stop)
        raise BlockflowError(f"no block, subsystem or state named {name!r}; {self._hint()}")

    def labels_of(self, name: str) -> list[str]:
        """The element labels that :meth:`slice` covers for ``name``.

        Parameters
        ----------
        name : str
            As for :meth:`slice`.

        Returns
        -------
        list of str
        """
        return list(self.labels[self.slice(name)])

    def _hint(self) -> str:
        stateful = [path for path, sl in self.blocks.items() if sl.stop > sl.start]
        return f"blocks with states are {stateful}" if stateful else "the diagram has no states"


def _check_name(name) -> None:
    if not isinstance(name, str):
        raise BlockflowError(f"got {name!r} ({type(name).__name__}), expected a name such as 'plant' or 'plant.x[0]'")
