"""The kernels' numba cache is keyed by the text of every kernel file together (compiled.kernels.cache):
a kernel inlines functions of other kernel files, whose change numba's own key would not see."""

from __future__ import annotations

import shutil

import pytest

pytest.importorskip("numba")

from blockflow.compiled.kernels import cache, hybrid, ode, rk, sde  # noqa: E402


def test_changing_any_kernel_file_changes_every_kernels_stamp(tmp_path):
    folder = tmp_path / "kernels"
    shutil.copytree(cache.KERNELS_DIR, folder, ignore=shutil.ignore_patterns("__pycache__"))
    before = cache.stamp_of(folder)
    assert before == cache.kernels_stamp()
    helper = folder / "hybrid_instants.py"              # a file whose functions hybrid.py inlines
    helper.write_text(helper.read_text() + "\n# edited\n")
    assert cache.stamp_of(folder) != before


@pytest.mark.parametrize("kernel", [ode.ode_column, rk.rk_value, sde.sde_fixed_batch, hybrid.hybrid_column])
def test_kernels_use_the_kernel_locator_in_the_kernel_cache_dir(kernel):
    impl = kernel._cache._impl
    assert isinstance(impl.locator, cache.KernelCacheLocator)
    assert impl.locator.get_source_stamp() == cache.kernels_stamp()
    assert kernel._cache._cache_path == str(cache.kernel_cache_dir())


def test_the_locator_leaves_other_files_to_numba(tmp_path):
    other = tmp_path / "model.py"
    other.write_text("def f():\n    return 1\n")
    namespace: dict = {}
    exec(compile(other.read_text(), str(other), "exec"), namespace)
    assert cache.KernelCacheLocator.from_function(namespace["f"], str(other)) is None
