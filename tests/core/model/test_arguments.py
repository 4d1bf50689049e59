"""Block.arguments(): recorded at the outermost constructor; ``type(b)(**b.arguments())`` is the same block."""

import numpy as np
import pytest
from file_cases import BLOCKS

import blocks
from blockflow import Block, BlockflowError
from blockflow.testing import eval_output


def same_block(a: Block, b: Block) -> None:
    assert type(a) is type(b) and repr(a) == repr(b)
    assert {n: p.width for n, p in a.inputs.items()} == {n: p.width for n, p in b.inputs.items()}
    assert {n: (p.width, p.depends_on) for n, p in a.outputs.items()} == \
           {n: (p.width, p.depends_on) for n, p in b.outputs.items()}
    assert a.params.keys() == b.params.keys()
    for name in a.params:
        assert np.array_equal(a.param_values()[name], b.param_values()[name])
    assert np.array_equal(a.x0, b.x0) and a.state_labels == b.state_labels
    assert a.sample_time == b.sample_time and list(a.events) == list(b.events)
    u = {name: np.linspace(0.3, 0.9, port.width) for name, port in a.inputs.items()}
    ya, yb = eval_output(a, 0.7, a.x0, **u), eval_output(b, 0.7, b.x0, **u)
    assert ya.keys() == yb.keys() and all(np.array_equal(ya[k], yb[k]) for k in ya)


@pytest.mark.parametrize("name", sorted(BLOCKS))
def test_every_library_block_is_rebuilt_from_its_arguments(name):
    block = BLOCKS[name]()
    args = block.arguments()
    assert args is not block.arguments()                      # a new dict each call
    same_block(block, type(block)(**args))


def test_only_the_given_arguments_by_name():
    assert blocks.Step(1.0).arguments() == {"time": 1.0}
    assert blocks.Pulse(1.0, 2.0, width=0.5).arguments() == {"amplitude": 1.0, "period": 2.0, "width": 0.5}
    assert blocks.Clock().arguments() == {} and blocks.Abs().arguments() == {}


def test_the_outermost_constructor_is_recorded():
    # TransferFunction.__init__ runs StateSpace.__init__ inside: the record is the TransferFunction call.
    tf = blocks.TransferFunction([2.0], [1.0, 1.0])
    assert tf.arguments() == {"num": [2.0], "den": [1.0, 1.0]}


class Scaled(blocks.Gain):
    """A subclass with its own constructor around the library's."""

    def __init__(self, factor: float, **options) -> None:
        super().__init__(2.0 * factor, **options)


class Packed(Block):
    """Positional *args: cannot be given by keyword."""

    def __init__(self, *widths: int) -> None:
        super().__init__()
        for i, w in enumerate(widths):
            self.add_input(f"u{i}", w)


class Custom(Packed):
    """Overrides arguments() to say how it is rebuilt."""

    def __init__(self, n: int) -> None:
        super().__init__(*([1] * n))
        self._n = n

    def arguments(self):
        return {"n": self._n}


def test_subclasses_var_keywords_and_positional_only():
    s = Scaled(1.5, width=2)
    assert s.arguments() == {"factor": 1.5, "width": 2}
    same_block(s, Scaled(**s.arguments()))
    with pytest.raises(BlockflowError, match=r"Packed.arguments\(\): .*\*args.*override arguments\(\)"):
        Packed(1, 2).arguments()
    assert Packed().arguments() == {}
    assert Custom(3).arguments() == {"n": 3} and len(Custom(**Custom(3).arguments()).inputs) == 3


def test_a_failed_constructor_records_nothing_and_does_not_leak():
    with pytest.raises(BlockflowError):
        blocks.Gain(np.nan)
    ok = blocks.Gain(1.0)                 # the next block is recorded as usual
    assert ok.arguments() == {"k": 1.0}


def test_arrays_and_lists_are_kept_as_they_were_at_the_call():
    A, k = np.array([[-1.0]]), [[2.0]]
    ss, g = blocks.StateSpace(A, [[1.0]], [[1.0]]), blocks.Gain(k)
    A[0, 0], k[0][0] = 5.0, 7.0                 # the caller changes its own objects afterwards
    assert ss.arguments()["A"].tolist() == [[-1.0]] and g.arguments() == {"k": [[2.0]]}
