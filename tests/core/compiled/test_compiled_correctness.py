"""The compiled backend fails as the Python backend does, is never stale, survives a damaged cache
and stops on Ctrl-C (issue 19, items 4, 5, 6 and 10)."""

import numpy as np
import pytest

pytest.importorskip("numba")

from blockflow import Diagram, simulate  # noqa: E402
from blockflow.errors import BlockEvaluationError  # noqa: E402
from blocks import Gain, Integrator, Source  # noqa: E402

TABLE = np.arange(3.0)


def boom(t):
    if t > 1.0:
        raise ValueError("too late")
    return t


#: Functions that are fine at t = 0 (a Source calls its function there when made) and fail after t = 1.
FAILING = {
    "floor division by zero": lambda t: 1 // int(2 - t) * 1.0,
    "modulo by zero": lambda t: 5 % int(2 - t) * 1.0,
    "int of NaN": lambda t: float(int(0.0 if t < 1 else np.nan)),
    "int of infinity": lambda t: float(int(0.0 if t < 1 else np.inf)),
    "index past the end": lambda t: TABLE[int(t * 2)],
    "a raise": boom,
}


def _diagram(func):
    d = Diagram()
    d.add("src", Source(func))
    d.add("gain", Gain(1.0))
    d.add("int", Integrator())
    d.connect("src.y", "gain.u")
    d.connect("gain.y", "int.u")
    return d


def _error(d, **options) -> BlockEvaluationError:
    with pytest.raises(BlockEvaluationError) as info:
        simulate(d, (0, 2), **options)
    return info.value


@pytest.mark.parametrize("case", list(FAILING))
def test_a_user_function_fails_as_in_python(case):
    d = _diagram(FAILING[case])
    python, numba = _error(d), _error(d, backend="numba")
    assert numba.block == python.block == "src"
    assert str(numba) == str(python)                 # the same exception, block and t, word for word
    assert type(numba.__cause__) is type(python.__cause__)


def test_a_user_function_failing_in_a_batch_or_an_ensemble_is_raised():
    # In a parallel loop numba loses a raised exception: the failure is recorded per column instead.
    d = _diagram(FAILING["index past the end"])
    batch = _error(d, backend="numba", params={"gain.k": np.linspace(1.0, 2.0, 8)})
    assert batch.block == "src" and "IndexError" in str(batch) and 1.0 < batch.t < 2.0
    d.replace("int", Integrator())
    ensemble = _error(d, backend="numba", method="EM", dt=1e-2, n_paths=16, seed=1, noise=False)
    assert ensemble.block == "src" and "IndexError" in str(ensemble)


def test_a_user_function_that_does_not_fail_gives_the_python_answer():
    d = _diagram(lambda t: TABLE[int(t)] + 7 // 2 + 7 % 3 + int(2.7))
    python, numba = simulate(d, (0, 2.5)), simulate(d, (0, 2.5), backend="numba")
    assert numba.status == python.status == "success"
    np.testing.assert_allclose(numba.x[0, -1], python.x[0, -1], rtol=1e-9)


class Doubled(Source):
    """A block whose compiled_form calls its function directly, not through ``_element``."""

    def compiled_form(self, p):
        from blockflow.model.block import ScalarForm

        return ScalarForm(outputs={"y": ["2.0 * {f}({t})"]}, names={"f": self.func})

    def scalar_form(self, p):
        return None                     # Source's form is f(t), not 2 f(t)

    def output(self, t, x, u, p):
        return {"y": 2.0 * super().output(t, x, u, p)["y"]}


def test_a_user_function_called_directly_by_a_compiled_form_fails_as_in_python():
    d = _diagram(FAILING["modulo by zero"])
    d.replace("src", Doubled(FAILING["modulo by zero"]))
    python, numba = _error(d), _error(d, backend="numba")
    assert numba.block == python.block == "src" and str(numba) == str(python)
    d.replace("src", Doubled(lambda t: t))
    np.testing.assert_allclose(simulate(d, (0, 1), backend="numba").x[0, -1], 1.0, rtol=1e-6)
