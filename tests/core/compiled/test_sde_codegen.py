"""The registered SDE methods' step formulas written inline (kernels.sde_codegen writes kernels.sde_unrolled):
the generated file is the generator's output, each method finds its loops by the text of its formulas, a
method a user registers runs by address, and both ways give the same paths bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from blockflow import Diagram, simulate
from blocks import Noise

pytest.importorskip("numba")

from test_sde_kernels import GBM  # noqa: E402  (d x = mu x dt + sigma x dW, multiplicative: Milstein's formulas)

from blockflow.compiled.kernels import formulas, sde_codegen, sde_unrolled  # noqa: E402
from blockflow.solvers import sde_methods  # noqa: E402

SCALE = 1.0


class Renamed(sde_methods.EM):
    """EM under another name: its formulas are EM's, and so are its loops."""

    name = "Renamed"


class Scaled(sde_methods.EM):
    """A formula that reads a global of its module: not written out, it runs by address."""

    name = "Scaled"

    @staticmethod
    def end_noise(y, g, g_end, g_stage, h, dw, i10):
        return y + SCALE * g * dw


class Halved(sde_methods.EM):
    """A formula of its own text: by address."""

    name = "Halved"

    @staticmethod
    def end_drift(x, f, f_stage, h):
        return x + (0.5 * h) * f + (0.5 * h) * f


def test_the_generated_module_is_the_generator_s_output():
    """sde_unrolled.py is what sde_codegen writes from the registered methods (run
    ``python -m blockflow.compiled.kernels.sde_codegen`` after changing a formula)."""
    assert sde_codegen.TARGET.read_text() == sde_codegen.source()
    assert sde_unrolled.METHODS == ("EM", "Milstein", "SRA1")
    assert sde_unrolled.FINGERPRINTS == tuple(formulas.fingerprint(sde_methods.SDE_METHODS[name])
                                              for name in sde_unrolled.METHODS)


def test_each_registered_method_names_its_generated_loops_and_a_user_s_runs_by_address():
    ids = {name: formulas.addresses(sde_methods.SDE_METHODS[name])[formulas.METHOD] for name in sde_unrolled.METHODS}
    assert ids == {"EM": 0, "Milstein": 1, "SRA1": 2}
    assert formulas.addresses(sde_methods.Milstein.formulas(True, True))[formulas.METHOD] == 0   # additive: EM's
    assert formulas.addresses(Renamed)[formulas.METHOD] == 0
    assert formulas.formula_text(Scaled.end_noise) is None
    for method in (Scaled, Halved):
        found = formulas.addresses(method)
        assert found[formulas.METHOD] == -1 and found[formulas.END_DRIFT] != 0 and found[formulas.END_NOISE] != 0


def _ou():
    d = Diagram()
    d.add("n", Noise(std=0.7, tau=0.3, initial=1.0))
    return d


def _growth():
    d = Diagram()
    d.add("b", GBM(0.8, 0.6))
    return d


CASES = {
    "EM": (_ou, dict(method="EM", dt=2**-8)),
    "Milstein": (_growth, dict(method="Milstein", dt=2**-8)),
    "SRA1 fixed": (_ou, dict(method="SRA1", dt=2**-8)),
    "SRA1 adaptive": (_ou, dict(method="SRA1", rtol=1e-3, atol=1e-3)),
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("n_paths", [1, 4])
def test_the_generated_loops_give_the_paths_of_the_formulas_called_by_address(monkeypatch, case, n_paths):
    make, options = CASES[case]
    run = dict(options, n_paths=n_paths, seed=7, backend="numba", t_eval=np.linspace(0.0, 2.0, 37))
    generated = simulate(make(), (0.0, 2.0), **run)
    monkeypatch.setattr(formulas, "generated_id", lambda method: -1)      # every formula by its cfunc
    by_address = simulate(make(), (0.0, 2.0), **run)
    assert generated.status == by_address.status == "success"
    assert (generated.nfev, generated.n_steps, generated.n_rejected) == (by_address.nfev, by_address.n_steps,
                                                                         by_address.n_rejected)
    np.testing.assert_array_equal(generated.x, by_address.x)


def test_a_user_method_with_formulas_of_its_own_runs_compiled_by_address(monkeypatch):
    monkeypatch.setitem(sde_methods.SDE_METHODS, "Halved", Halved)
    run = dict(n_paths=3, seed=7, dt=2**-8)
    halved = simulate(_ou(), (0.0, 1.0), method="Halved", backend="numba", **run)
    python = simulate(_ou(), (0.0, 1.0), method="Halved", backend="python", **run)
    assert halved.backend == "numba"
    np.testing.assert_allclose(halved.x, python.x, rtol=1e-12, atol=1e-12)
