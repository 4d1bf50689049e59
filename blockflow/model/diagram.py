"""The Diagram builder: add blocks, connect ports, replace blocks, expose ports.

A diagram is a description, like a block. Wiring is checked as it is made
(unknown block or port, width mismatch, an input wired twice); whole-diagram
checks (unwired inputs, algebraic loops) happen in :func:`blockflow.compile`.
A diagram with exposed inputs and outputs can itself be added to another
diagram as a subsystem; compiling flattens it, so states and signals get
hierarchical names such as ``"feedback_loop.plant.x[0]"``.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Iterable
from typing import Union

import networkx as nx

from ..errors import BlockflowError, DuplicateNameError, WidthMismatchError, WiringError
from .block import ADDED_BLOCK_CHANGED, CHANGES, Block, check_name, input_widths, output_widths

Node = Union[Block, "Diagram"]

#: The most leaf blocks a notebook draws (Diagram._repr_svg_); a bigger diagram shows its repr.
SVG_MAX_BLOCKS = 60

def _changes(method):
    """Mark a method that changes the diagram: it gives the diagram a new revision."""
    @functools.wraps(method)
    def changing(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        finally:
            self._changed = next(CHANGES)
    return changing


def _kind(node: Node) -> str:
    return "Diagram" if isinstance(node, Diagram) else type(node).__name__


def _check_block_name(where: str, name) -> str:
    """A block or port name: an identifier (check_name's rule), as a WiringError."""
    try:
        return check_name("block" if where in ("add",) else "port", name)
    except BlockflowError as exc:
        raise WiringError(f"{where}: {exc}") from None




class Diagram:
    """A block diagram under construction.

    Examples
    --------
    >>> d = Diagram()
    >>> d.add("r", Step())
    >>> d.add("plant", TransferFunction([2], [1, 1]))
    >>> d.connect("r.y", "plant.u")
    >>> res = simulate(d, (0, 5))
    """

    def __init__(self) -> None:
        self._nodes: dict[str, Node] = {}
        self._subsystems: set[str] = set()      # names of the nodes that are diagrams
        # destination (block, port) -> source (block, port); one wire per input.
        self._wires: dict[tuple[str, str], tuple[str, str]] = {}
        # exposed input name -> internal inputs it drives; exposed output -> internal output.
        self._exposed_inputs: dict[str, list[tuple[str, str]]] = {}
        self._exposed_outputs: dict[str, tuple[str, str]] = {}
        self._changed = next(CHANGES)
        # simulate() keeps here the system it compiled: (revision, inputs key, system, inputs).
        self._compiled = None
        #: Run settings a file stored with the diagram (see to_dict); simulate() never reads them itself.
        self.settings: dict = {}
        #: Where an editor drew the blocks (the file's optional ``layout`` section); simulate() never reads it.
        self.layout: dict = {}

    @property
    def revision(self) -> int:
        """A number that grows with every change to the diagram, its subsystems or its blocks.

        ``simulate(diagram)`` keeps the system compiled for one revision and
        compiles again only when the revision has changed.
        """
        inner = [self._nodes[name].revision for name in self._subsystems]
        return max(self._changed, ADDED_BLOCK_CHANGED[0], *inner)

    # -- building ---------------------------------------------------------
    @_changes
    def add(self, name: str, block: Node) -> Node:
        """Add ``block`` (a :class:`Block` or a :class:`Diagram`) under ``name``.

        A diagram is added as an independent copy (see :meth:`copy`), so the
        same subsystem can be added twice and later changes to either
        (``replace("p1.plant", ...)``) or to the original touch nothing else.
        Blocks are descriptions that nothing changes, and are shared.

        Parameters
        ----------
        name : str
            The block's name in this diagram, an identifier not yet used.
        block : Block or Diagram
            What to add.

        Returns
        -------
        Block or Diagram
            What was added (the copy, for a diagram).

        Raises
        ------
        DuplicateNameError
            If a block of that name exists.
        WiringError
            If ``name`` is not an identifier or ``block`` is not a block or diagram.
        """
        _check_block_name("add", name)
        if name in self._nodes:
            raise DuplicateNameError(
                f"add: a block named {name!r} already exists ({_kind(self._nodes[name])}); "
                "choose another name, or use replace() to swap it", block=name
            )
        self._check_node(name, block)
        if isinstance(block, Diagram):
            block = block.copy()
        self._hold(name, block)
        return block

    def _hold(self, name: str, node: Node) -> None:
        """Keep ``node`` under ``name``, noting what revision() has to look at."""
        self._nodes[name] = node
        if isinstance(node, Diagram):
            self._subsystems.add(name)
        else:
            self._subsystems.discard(name)
            node._added = True

    def copy(self) -> Diagram:
        """An independent copy: the same blocks, wiring and exposed ports.

        Every subsystem is copied too, so that changing one never changes the
        other.
        """
        other = Diagram()
        other._nodes = {name: (node.copy() if isinstance(node, Diagram) else node)
                        for name, node in self._nodes.items()}
        other._subsystems = set(self._subsystems)
        other._wires = dict(self._wires)
        other._exposed_inputs = {name: list(targets) for name, targets in self._exposed_inputs.items()}
        other._exposed_outputs = dict(self._exposed_outputs)
        other.settings = copy.deepcopy(self.settings)
        other.layout = copy.deepcopy(self.layout)
        return other

    # -- files (see blockflow.io) ----------------------------------------------------------
    def to_dict(self, settings: dict | None = None) -> dict:
        """The diagram as a dict of plain JSON data: what :func:`blockflow.save` writes.

        Holds a top-level ``"format"`` version, every block (its registered
        type name, constructor arguments, parameters and initial states) in
        insertion order, subsystems as nested dicts, the wires in the order
        they were made, the exposed ports and the run settings. See the
        documentation's chapter on files.

        Parameters
        ----------
        settings : dict, optional
            Run settings to store (``tspan``, ``method``, ``rtol``, ...);
            default: :attr:`settings`.

        Returns
        -------
        dict

        Raises
        ------
        FileFormatError
            If a block cannot be written: a lambda (write it as an expression
            string), an unregistered block class or function.
        """
        from ..io.format import to_dict

        return to_dict(self, settings)

    @classmethod
    def from_dict(cls, data: dict) -> Diagram:
        """The diagram of a dict made by :meth:`to_dict` (or read from a file); runs no code from it.

        Parameters
        ----------
        data : dict

        Returns
        -------
        Diagram
            With :attr:`settings` from the data (``{}`` when it has none).

        Raises
        ------
        FileFormatError
            For anything else, naming the place (``blocks.plant.args.num[2]``).
        """
        from ..io.format import from_dict

        return from_dict(data, cls)

    @_changes
    def remove(self, name: str) -> Node:
        """Remove block ``name`` with every wire to or from it.

        A block that carries an exposed port of this diagram cannot be
        removed (the port would dangle): :meth:`replace` it instead.

        Parameters
        ----------
        name : str
            The block, dotted for a block inside a subsystem
            (``"feedback_loop.plant"``).

        Returns
        -------
        Block or Diagram
            The removed block.
        """
        head, rest = self._dotted("remove", name)
        if rest:
            inner = self._subsystem("remove", head, name)
            try:
                return inner.remove(rest)
            except WiringError as exc:
                raise WiringError(f"{exc} (inside subsystem {head!r})", block=f"{head}.{exc.block}"
                                  if exc.block else head) from None
        exposed = [n for n, targets in self._exposed_inputs.items() if any(b == head for b, _ in targets)]
        exposed += [n for n, (b, _) in self._exposed_outputs.items() if b == head]
        if exposed:
            raise WiringError(
                f"remove: block {head!r} carries the exposed port(s) {exposed} of this diagram; "
                "replace() it with a block that has the same ports instead", block=head)
        self._wires = {dst: src for dst, src in self._wires.items() if dst[0] != head and src[0] != head}
        self._subsystems.discard(head)
        return self._nodes.pop(head)

    @_changes
    def disconnect(self, dst: str) -> str:
        """Remove the wire into input ``dst``; return its source.

        Parameters
        ----------
        dst : str
            A wired input, ``"block.port"``.

        Returns
        -------
        str
            The output that was wired to it, ``"block.port"``.
        """
        block, port = self._split("disconnect", dst)
        self._port_width("disconnect", block, port, "input")
        if (block, port) not in self._wires:
            raise WiringError(f"disconnect: input '{dst}' is not wired; wired inputs of {block!r} are "
                              f"{sorted(p for b, p in self._wires if b == block)}", block=block, port=port)
        src = self._wires.pop((block, port))
        return f"{src[0]}.{src[1]}"

    @_changes
    def connect(self, src: str, dst: str) -> None:
        """Wire output ``src`` to input ``dst``.

        Parameters
        ----------
        src : str
            An output port, ``"block.port"``.
        dst : str
            An input port that is not wired yet, ``"block.port"``, of the same
            width.

        Raises
        ------
        WiringError
            If a block or port is unknown or ``dst`` is already wired.
        WidthMismatchError
            If the two ports have different widths.
        """
        sblock, sport = self._split("connect", src)
        dblock, dport = self._split("connect", dst)
        swidth = self._port_width("connect", sblock, sport, "output")
        dwidth = self._port_width("connect", dblock, dport, "input")
        if swidth != dwidth:
            raise WidthMismatchError(
                f"connect: width mismatch: '{src}' (width {swidth}) -> '{dst}' (width {dwidth})",
                source=src, destination=dst, source_width=swidth, destination_width=dwidth,
            )
        self._check_free_input("connect", (dblock, dport))
        self._wires[(dblock, dport)] = (sblock, sport)

    @_changes
    def replace(self, name: str, block: Node) -> Node:
        """Swap the block at ``name`` for ``block``, keeping its wiring by port name.

        Every wired port must exist on the new block with the same width; the
        number of states may differ.

        Parameters
        ----------
        name : str
            The block to replace, dotted for subsystems
            (``"feedback_loop.plant_model"``).
        block : Block or Diagram
            The new block (a diagram is added as a copy).

        Returns
        -------
        Block or Diagram
            What is now at ``name`` (the copy, for a diagram).
        """
        head, rest = self._dotted("replace", name)
        if rest:
            return self._subsystem("replace", head, name).replace(rest, block)
        self._check_node(name, block)
        if isinstance(block, Diagram):
            block = block.copy()
        ins, outs = input_widths(block), output_widths(block)
        old_ins, old_outs = input_widths(self._nodes[name]), output_widths(self._nodes[name])
        for kind, new, old, used in (("input", ins, old_ins, self._used_inputs(name)),
                                     ("output", outs, old_outs, self._used_outputs(name))):
            for port in sorted(used):
                if port not in new:
                    raise WiringError(
                        f"replace: {kind} '{name}.{port}' is wired, but the new {_kind(block)} has no "
                        f"{kind} {port!r}; its {kind}s are {list(new)}", block=name, port=port
                    )
                if new[port] != old[port]:
                    raise WidthMismatchError(
                        f"replace: width mismatch at '{name}.{port}': wired with width {old[port]}, "
                        f"the new {_kind(block)} has width {new[port]}", block=name, port=port
                    )
        self._hold(name, block)
        return block

    @_changes
    def expose_input(self, name: str, targets: str | Iterable[str]) -> None:
        """Make ``name`` an input of this diagram that drives internal inputs.

        Parameters
        ----------
        name : str
            The exposed input's name, an identifier not yet exposed.
        targets : str or list of str
            The internal input(s) it drives: one ``"block.port"`` or several
            of equal width, none of them wired.
        """
        _check_block_name("expose_input", name)
        if name in self._exposed_inputs or name in self._exposed_outputs:
            raise DuplicateNameError(f"expose_input: port name {name!r} is already exposed", port=name)
        if isinstance(targets, str):
            targets = [targets]
        elif isinstance(targets, (list, tuple)):
            targets = list(targets)
        else:
            raise WiringError(f"expose_input: targets of {name!r} got {targets!r}, expected 'block.port' or a list "
                              "of them", port=name)
        if not targets:
            raise WiringError(f"expose_input: {name!r} needs at least one target 'block.port'")
        resolved, widths = [], set()
        for target in targets:
            block, port = self._split("expose_input", target)
            widths.add(self._port_width("expose_input", block, port, "input"))
            self._check_free_input("expose_input", (block, port))
            resolved.append((block, port))
        if len(widths) > 1:
            raise WidthMismatchError(
                f"expose_input: targets of {name!r} have different widths: "
                + ", ".join(f"'{b}.{p}' (width {self._port_width('', b, p, 'input')})" for b, p in resolved)
            )
        if len(set(resolved)) != len(resolved):
            raise WiringError(f"expose_input: targets of {name!r} repeat a port: {targets}")
        self._exposed_inputs[name] = resolved

    @_changes
    def expose_output(self, name: str, source: str) -> None:
        """Make ``name`` an output of this diagram carrying internal output ``source``.

        Parameters
        ----------
        name : str
            The exposed output's name, an identifier not yet exposed.
        source : str
            The internal output, ``"block.port"``.
        """
        _check_block_name("expose_output", name)
        if name in self._exposed_inputs or name in self._exposed_outputs:
            raise DuplicateNameError(f"expose_output: port name {name!r} is already exposed", port=name)
        block, port = self._split("expose_output", source)
        self._port_width("expose_output", block, port, "output")
        self._exposed_outputs[name] = (block, port)

    # -- reading ----------------------------------------------------------
    @property
    def blocks(self) -> dict[str, Node]:
        """The blocks (and subsystems) by name, in insertion order."""
        return dict(self._nodes)

    @property
    def wires(self) -> list[tuple[str, str]]:
        """The wires as ``("src.port", "dst.port")`` pairs, in the order they were made."""
        return [(f"{s}.{sp}", f"{d}.{dp}") for (d, dp), (s, sp) in self._wires.items()]

    @property
    def exposed_inputs(self) -> dict[str, list[str]]:
        """Exposed input name -> the internal inputs it drives."""
        return {name: [f"{b}.{p}" for b, p in targets] for name, targets in self._exposed_inputs.items()}

    @property
    def exposed_outputs(self) -> dict[str, str]:
        """Exposed output name -> the internal output it carries."""
        return {name: f"{b}.{p}" for name, (b, p) in self._exposed_outputs.items()}

    def input_widths(self) -> dict[str, int]:
        """Widths of the exposed inputs."""
        return {name: self._port_width("", *targets[0], "input") for name, targets in self._exposed_inputs.items()}

    def output_widths(self) -> dict[str, int]:
        """Widths of the exposed outputs."""
        return {name: self._port_width("", b, p, "output") for name, (b, p) in self._exposed_outputs.items()}

    def source_of(self, dst: str) -> str | None:
        """The output wired to input ``dst``, or None.

        Parameters
        ----------
        dst : str
            An input port, ``"block.port"``.

        Returns
        -------
        str or None
            ``"block.port"`` of the source, None when ``dst`` is not wired.
        """
        src = self._wires.get(self._split("source_of", dst))
        return None if src is None else f"{src[0]}.{src[1]}"

    @property
    def graph(self) -> nx.DiGraph:
        """This level's port graph, a ``networkx.DiGraph``.

        Nodes are ``"block.port"`` (attribute ``kind`` is ``"input"`` or
        ``"output"``), edges are wires and, for leaf blocks, direct
        feedthrough (``depends_on``). Subsystems appear by their exposed
        ports; :func:`blockflow.compile` builds the flat graph.
        """
        g = nx.DiGraph()
        for name, node in self._nodes.items():
            for port in input_widths(node):
                g.add_node(f"{name}.{port}", kind="input", block=name)
            for port in output_widths(node):
                g.add_node(f"{name}.{port}", kind="output", block=name)
            if isinstance(node, Block):
                for out in node.outputs.values():
                    g.add_edges_from((f"{name}.{d}", f"{name}.{out.name}") for d in out.depends_on)
        g.add_edges_from(self.wires)
        return g

    # -- description --------------------------------------------------------
    def summary(self, indent: str = "") -> str:
        """A readable listing of the diagram.

        Every block with its ports (name[width]), states and what it
        computes; subsystems with their exposed ports, indented; then the
        wires (with their widths) and the exposed ports.

        Parameters
        ----------
        indent : str
            Prefix of every line (subsystems are listed with a deeper one).

        Returns
        -------
        str
        """
        lines = []
        for name, node in self._nodes.items():
            if isinstance(node, Diagram):
                ins = ", ".join(f"{p}[{w}]" for p, w in node.input_widths().items()) or "-"
                outs = ", ".join(f"{p}[{w}]" for p, w in node.output_widths().items()) or "-"
                n = node._n_states()
                lines.append(f"{indent}  {name}: subsystem({ins} -> {outs}; {len(node._nodes)} blocks"
                             + (f", {n} state{'s' if n != 1 else ''})" if n else ")"))
                lines.append(node.summary(indent + "    "))
            else:
                lines.append(f"{indent}  {name}: {node!r}")
        widths = {f"{b}.{p}": w for b, node in self._nodes.items() for p, w in output_widths(node).items()}
        for src, dst in self.wires:
            lines.append(f"{indent}  {src} -> {dst}" + (f"  [{widths[src]}]" if widths[src] > 1 else ""))
        for name, targets in self.exposed_inputs.items():
            lines.append(f"{indent}  input {name} -> {', '.join(targets)}")
        for name, source in self.exposed_outputs.items():
            lines.append(f"{indent}  output {name} <- {source}")
        return "\n".join(lines)

    def _n_states(self) -> int:
        return sum(n._n_states() if isinstance(n, Diagram) else n.n_states for n in self._nodes.values())

    def __str__(self) -> str:
        n_blocks, n_states = len(self._nodes), self._n_states()
        return (f"Diagram with {n_blocks} block{'s' if n_blocks != 1 else ''}, {len(self._wires)} "
                f"wire{'s' if len(self._wires) != 1 else ''}, {n_states} state{'s' if n_states != 1 else ''}:\n"
                f"{self.summary()}")

    def __repr__(self) -> str:
        ins = ", ".join(self._exposed_inputs) or "-"
        outs = ", ".join(self._exposed_outputs) or "-"
        return f"Diagram({len(self._nodes)} blocks, {len(self._wires)} wires; inputs {ins}; outputs {outs})"

    # -- internals ----------------------------------------------------------
    def _check_node(self, name: str, node: object) -> None:
        if node is self:
            raise WiringError(f"add: a diagram cannot contain itself (as {name!r})", block=name)
        if isinstance(node, Diagram):
            return           # added as a copy: no cycle can arise
        if not isinstance(node, Block):
            hint = ""
            kind = type(node).__name__
            if type(node).__module__.split(".")[0] == "control":
                wrapper = "TransferFunction" if "TransferFunction" in kind else "StateSpace"
                hint = f"; wrap it in a block: blocks.{wrapper}(sys) (python-control systems are not blocks)"
            elif type(node) is type:
                hint = f"; {node.__name__} is a class: add an instance, {node.__name__}(...)"
            raise WiringError(f"add: {name!r} is a {kind}, expected a blockflow Block or Diagram{hint}", block=name)
        if "_inputs" not in node.__dict__:
            raise WiringError(
                f"add: {type(node).__name__} {name!r} was not initialised; its __init__ must call super().__init__()",
                block=name,
            )

    def _dotted(self, where: str, name: str) -> tuple[str, str]:
        if not isinstance(name, str) or not name:
            raise WiringError(f"{where}: got {name!r}, expected a block name such as 'plant' or 'loop.plant'")
        head, _, rest = name.partition(".")
        if head not in self._nodes:
            raise WiringError(f"{where}: no block {head!r}; blocks are {list(self._nodes)}", block=head)
        return head, rest

    def _subsystem(self, where: str, head: str, name: str) -> Diagram:
        inner = self._nodes[head]
        if not isinstance(inner, Diagram):
            raise WiringError(f"{where}: {head!r} is a {_kind(inner)}, not a subsystem; cannot {where} {name!r}",
                              block=head)
        return inner

    def _split(self, where: str, ref: str) -> tuple[str, str]:
        if not isinstance(ref, str) or ref.count(".") != 1:
            hint = ""
            if isinstance(ref, str) and ref.count(".") > 1:
                hint = ("; a port inside a subsystem is reached through the subsystem's exposed ports "
                        "(expose_input / expose_output)")
            raise WiringError(
                f"{where}: {ref!r} is not a port reference; expected 'block.port' (e.g. 'plant.y') "
                f"naming a block of this diagram{hint}"
            )
        block, port = ref.split(".")
        return block, port

    def _port_width(self, where: str, block: str, port: str, kind: str) -> int:
        if block not in self._nodes:
            raise WiringError(f"{where}: no block {block!r} in this diagram; blocks are {list(self._nodes)}",
                              block=block, port=port)
        node = self._nodes[block]
        ports = input_widths(node) if kind == "input" else output_widths(node)
        if port not in ports:
            other = output_widths(node) if kind == "input" else input_widths(node)
            hint = ""
            if port in other:
                hint = f" ('{block}.{port}' is an {'output' if kind == 'input' else 'input'}; wires go from an output to an input)"
            raise WiringError(
                f"{where}: {_kind(node)} {block!r} has no {kind} {port!r}; its {kind}s are {list(ports)}{hint}",
                block=block, port=port,
            )
        return ports[port]

    def _check_free_input(self, where: str, dst: tuple[str, str]) -> None:
        ref = f"{dst[0]}.{dst[1]}"
        if dst in self._wires:
            s = self._wires[dst]
            raise WiringError(
                f"{where}: input '{ref}' is already wired from '{s[0]}.{s[1]}'; an input takes "
                "one wire (add the signals with a Sum block, or disconnect() it first)", block=dst[0], port=dst[1]
            )
        for name, targets in self._exposed_inputs.items():
            if dst in targets:
                raise WiringError(f"{where}: input '{ref}' is already driven by the exposed input {name!r}",
                                  block=dst[0], port=dst[1])

    def _used_inputs(self, name: str) -> set[str]:
        used = {port for (block, port) in self._wires if block == name}
        used |= {port for targets in self._exposed_inputs.values() for block, port in targets if block == name}
        return used

    def _used_outputs(self, name: str) -> set[str]:
        used = {port for (block, port) in self._wires.values() if block == name}
        used |= {port for block, port in self._exposed_outputs.values() if block == name}
        return used

    # -- pictures (see blockflow.analysis.drawing) -------------------------------------
    # Imported on use: the model does not load the analysis layer until a picture is asked for.
    # drawing never imports this module, so the import graph stays acyclic (tests/core/test_imports.py).
    def draw(self, ax=None, *, title: str | None = None, figsize: tuple[float, float] | None = None,
             show_types: bool = True):
        """Draw the diagram with matplotlib; return the figure.

        Blocks, labelled wires, subsystems framed: see
        :func:`blockflow.drawing.draw`.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Draw into these axes (default: a new figure).
        title : str, optional
            Default: ``"Diagram: N blocks, M wires"``.
        figsize : (width, height), optional
            Default: from the size of the layout.
        show_types : bool
            Show each block's type and description under its name.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from ..analysis.drawing import draw

        return draw(self, ax, title=title, figsize=figsize, show_types=show_types)

    def _repr_svg_(self) -> str | None:
        """The drawing (:meth:`draw`) as SVG, what Jupyter shows for a diagram.

        Up to ``SVG_MAX_BLOCKS`` (60) leaf blocks; above that it returns
        None, so that Jupyter shows the one-line ``repr`` instead of a slow,
        huge picture (``d.draw()`` still draws it, ``print(d.summary())``
        lists it). Made by :func:`blockflow.analysis.svg.to_svg`, on a
        figure pyplot never sees: no second (PNG) picture, no open figure.
        """
        if self._n_leaves() > SVG_MAX_BLOCKS:
            return None
        from ..analysis.svg import to_svg

        return to_svg(self)

    def _n_leaves(self) -> int:
        return sum(n._n_leaves() if isinstance(n, Diagram) else 1 for n in self._nodes.values())

    def to_dot(self, *, title: str | None = None, rankdir: str = "LR") -> str:
        """The diagram as Graphviz DOT text. See :func:`blockflow.drawing.to_dot`.

        Parameters
        ----------
        title : str, optional
            Graph label (default: none).
        rankdir : str
            Graphviz ``rankdir``: "LR" (signals flow left to right, default) or "TB".

        Returns
        -------
        str
        """
        from ..analysis.drawing import to_dot

        return to_dot(self, title=title, rankdir=rankdir)
