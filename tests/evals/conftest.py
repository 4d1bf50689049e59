"""The evals on both backends: ``both_backends`` runs a module's ``simulate`` on the compiled backend too."""

import warnings

import pytest

import blockflow


def compiled_simulate(monkeypatch, namespace: dict) -> None:
    """Make ``simulate`` in ``namespace`` (a test module's globals) run with ``backend="auto"``: compiled where
    blockflow.compiled can (the point of the eval), on the Python backend with a warning where it cannot."""
    pytest.importorskip("numba")

    def simulate(*args, **options):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", blockflow.BlockflowWarning)
            return blockflow.simulate(*args, backend="auto", **options)

    monkeypatch.setitem(namespace, "simulate", simulate)


@pytest.fixture(params=["python", "numba"])
def backend(request):
    """The backend a parametrised eval runs on."""
    return request.param


@pytest.fixture
def on_backend(backend, monkeypatch):
    """``on_backend(globals())`` in an autouse fixture runs the module's evals on both backends."""
    def apply(namespace: dict) -> None:
        if backend == "numba":
            compiled_simulate(monkeypatch, namespace)
    return apply
