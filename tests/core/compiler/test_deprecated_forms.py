"""A user block that still defines a form keeps working: a DeprecationWarning, and the traced graph runs."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from blockflow import Block, Diagram, LinearForm, ScalarForm, compile, simulate
from blockflow.compiler import deprecated_forms


class OldLag(Block):
    """x' = (u - x) / tau with a linear form that is *wrong* (a factor 2): the form is not read."""

    def __init__(self, tau=0.5):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1)
        self.add_param("tau", tau, positive=True)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return (u["u"] - x) / p["tau"]

    def linear_form(self, p):
        return LinearForm(C={"y": np.eye(1)}, D={}, A=np.array([[-2.0 / p["tau"]]]),
                          B={"u": np.array([[2.0 / p["tau"]]])})

    def scalar_form(self, p):
        return ScalarForm(outputs={"y": ["{x[0]}"]}, derivs=["0.0"])


def _loop():
    d = Diagram()
    d.add("lag", OldLag())
    d.expose_input("r", "lag.u")
    return d


def test_a_form_gives_one_deprecation_warning_per_class_naming_it():
    deprecated_forms._warned.discard(OldLag)
    with pytest.warns(DeprecationWarning, match="OldLag defines linear_form, scalar_form") as record:
        compile(_loop(), inputs={"r": 1.0})
        compile(_loop(), inputs={"r": 1.0})
    assert sum("OldLag" in str(w.message) for w in record) == 1
    assert "traced graph is what runs" in str(record[0].message)


@pytest.mark.parametrize("backend", ["python", "numba"])
def test_the_traced_graph_runs_not_the_form(backend):
    if backend == "numba":
        pytest.importorskip("numba")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        for kind in ("plain", "fused", "generated"):
            system = compile(_loop(), inputs={"r": 1.0}).with_backend(kind)
            np.testing.assert_allclose(system.rhs(0.0, np.array([0.25])), [(1.0 - 0.25) / 0.5], rtol=1e-15)
        result = simulate(_loop(), (0.0, 1.0), inputs={"r": 1.0}, backend=backend, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(result.state("lag.x")[..., -1], 1.0 - np.exp(-1.0 / 0.5), rtol=1e-8)


def test_the_library_defines_no_form():
    import blocks

    offenders = {name: deprecated_forms.defined_forms(getattr(blocks, name)) for name in blocks.__all__
                 if isinstance(getattr(blocks, name), type) and issubclass(getattr(blocks, name), Block)}
    assert {name: forms for name, forms in offenders.items() if forms} == {}
