"""TransferFunction's coefficients ``num`` and ``den`` as runtime parameters (issue 11, item 2).

References are independent of the override path: diagrams built with the coefficients of each variant,
``control.ss2tf`` for the coefficients of a realisation, and the exact scaling ``y(k) = k y(1)`` of a linear
chain for a gain sweep.
"""

import control as ct
import numpy as np
import pytest

from blockflow import Block, Diagram, ParameterError, compile, simulate
from blocks import Constant, Gain, Sensor, Sine, Sum, TransferFunction

NUM, DEN = [458.0], [1.0, 31.0, 259.0, 229.0]          # Rohrs' truth plant, S = diag(1, 16, 64)
SPAN, T = (0.0, 6.0), np.linspace(0.0, 6.0, 13)
TIGHT = {"rtol": 1e-10, "atol": 1e-12}
# Dens the block's scaling S = diag(1, 16, 64) also suits (a block built with one chooses the same S):
# a slower and a faster third pole, a lighter damping.
SAME_SCALING = [[1.0, 31.0, 259.0, 229.0 * 0.8], [1.0, 33.0, 290.0, 300.0], [1.0, 25.0, 250.0, 229.0]]
BACKENDS = ["plain", "fused"]


def loop(num=NUM, den=DEN, x0=0.0) -> Diagram:
    """A linear loop: r = sin 2t, u = 0.5 (r - y), y = plant(u)."""
    d = Diagram()
    d.add("r", Sine(1.0, 2.0))
    d.add("e", Sum("+-"))
    d.add("k", Gain(0.5))
    d.add("plant", TransferFunction(num, den, x0=x0))
    d.connect("r.y", "e.u0")
    d.connect("e.y", "k.u")
    d.connect("k.y", "plant.u")
    d.connect("plant.y", "e.u1")
    return d


def chain(num=NUM, den=DEN) -> Diagram:
    """An open chain: r = sin 2t -> plant -> a sensor lag. Linear in the plant's gain."""
    d = Diagram()
    d.add("r", Sine(1.0, 2.0))
    d.add("plant", TransferFunction(num, den))
    d.add("sensor", Sensor(0.05))
    d.connect("r.y", "plant.u")
    d.connect("plant.y", "sensor.u")
    return d


def run(model, **kw):
    return simulate(model, SPAN, t_eval=T, **TIGHT, **kw)


def relative(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


# -- the parameters ----------------------------------------------------------------------------------
def test_num_and_den_are_parameters_beside_the_realisation():
    block = TransferFunction(NUM, [2.0, 62.0, 518.0, 458.0])             # normalised by den[0] = 2
    p = block.param_values()
    assert list(p) == ["A", "B", "C", "num", "den"]
    np.testing.assert_array_equal(p["num"], [0, 0, 0, 229.0])            # padded to len(den)
    np.testing.assert_array_equal(p["den"], DEN)                          # monic
    proper = TransferFunction([1, 2], [1, 1]).param_values()              # (s + 2)/(s + 1)
    assert list(proper) == ["A", "B", "C", "D", "num", "den"]
    np.testing.assert_array_equal(proper["num"], [1, 2])


@pytest.mark.parametrize("den", SAME_SCALING)
def test_a_den_override_sets_the_realisation_of_a_block_built_with_it(den):
    system = compile(loop()).with_params({"plant.den": den})
    built = TransferFunction(NUM, den)
    assert np.array_equal(built.scaling, [1, 16, 64])
    for name in ("A", "B", "C"):
        np.testing.assert_array_equal(system.params[f"plant.{name}"], built.param_values()[name])
    np.testing.assert_array_equal(system.params["plant.den"], den)
    np.testing.assert_array_equal(system.params["plant.num"], [0, 0, 0, 458.0])


@pytest.mark.parametrize("backend", BACKENDS)
def test_den_override_gives_the_trajectory_of_a_diagram_built_with_it(backend):
    system = compile(loop()).with_backend(backend)
    for den in SAME_SCALING:
        res = run(system.with_params({"plant.den": den}))
        ref = run(compile(loop(den=den)).with_backend(backend))
        assert res.status == ref.status == "success"
        assert relative(res.x, ref.x) <= 1e-12


@pytest.mark.parametrize("backend", BACKENDS)
def test_num_override_gives_the_trajectory_of_a_diagram_built_with_it(backend):
    system = compile(loop()).with_backend(backend)
    for num, given in ([916.0], 916.0), ([916.0], [916.0]), ([3.0, 458.0], [0, 0, 3, 458]):
        res = run(system.with_params({"plant.num": given}))
        ref = run(compile(loop(num=num)).with_backend(backend))
        assert relative(res.x, ref.x) <= 1e-12


def test_the_block_keeps_its_coordinates_for_a_den_of_another_scaling():
    # den = (s + 4)(s + 10)(s + 100): a block built with it chooses S' = diag(1, 64, 1024), not the block's S.
    den = np.poly([-4.0, -10.0, -100.0])
    x0 = np.array([0.3, -0.2, 0.1])                                       # in the block's coordinates x = S^-1 w
    built = TransferFunction(NUM, den)
    s, s_built = TransferFunction(NUM, DEN).scaling, built.scaling
    assert not np.array_equal(s, s_built)
    res = run(compile(loop(x0=x0)).with_params({"plant.den": den}))
    ref = run(compile(loop(den=den, x0=s * x0 / s_built)))               # the same w0 in the other coordinates
    w, w_ref = s[:, None] * res.state("plant.x"), s_built[:, None] * ref.state("plant.x")
    # Other coordinates, other steps: each run is within a few rtol = 1e-10 of the exact solution.
    assert relative(w, w_ref) <= 1e-8
    assert relative(res.signal("plant.y"), ref.signal("plant.y")) <= 1e-8


def test_a_den_need_not_be_monic():
    system = compile(loop())
    doubled = system.with_params({"plant.den": 2 * np.array(DEN)})        # 458/(2 den) = 229/den
    ref = run(compile(loop(num=[229.0])))
    assert relative(run(doubled).x, ref.x) <= 1e-12
    np.testing.assert_array_equal(doubled.params["plant.B"], TransferFunction([229.0], DEN).param_values()["B"])


def test_a_biproper_block_sweeps_its_feedthrough():
    # (s + 2)/(s + 1): D = 1. num -> (3 s + 1): D = 3, B = 1 - 3 = -2; num -> (0 s + 5): D = 0.
    d = Diagram()
    d.add("r", Constant(1.0))
    d.add("tf", TransferFunction([1, 2], [1, 1]))
    d.connect("r.y", "tf.u")
    system = compile(d)
    three = system.with_params({"tf.num": [3, 1]})
    np.testing.assert_array_equal(three.params["tf.D"], [[3.0]])
    np.testing.assert_array_equal(three.params["tf.B"], [[-2.0]])
    zero_d = system.with_params({"tf.num": [0, 5]})
    np.testing.assert_array_equal(zero_d.params["tf.D"], [[0.0]])
    # y(t) of 5/(s + 1) for a unit step: 5 (1 - e^-t).
    res = simulate(zero_d, (0, 2), t_eval=[0.5, 1.0, 2.0], **TIGHT)
    np.testing.assert_allclose(res.signal("tf.y")[0], 5 * (1 - np.exp(-res.t)), rtol=1e-8)


def test_a_static_gain_takes_a_new_den():
    d = Diagram()
    d.add("r", Constant(2.0))
    d.add("tf", TransferFunction([3], [2]))                               # y = 1.5 u: num = [1.5], den = [1]
    d.connect("r.y", "tf.u")
    system = compile(d).with_params({"tf.den": [4.0]})                    # 1.5/4
    np.testing.assert_array_equal(system.params["tf.D"], [[0.375]])
    np.testing.assert_array_equal(system.signals(0.0, np.zeros(0))["tf.y"], [0.75])
    both = compile(d).with_params({"tf.num": 3.0, "tf.den": [2.0]})
    np.testing.assert_array_equal(both.params["tf.D"], [[1.5]])


# -- batches ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["plain", "fused"])
def test_a_batch_of_dens_equals_separate_builds(backend):
    system = compile(loop()).with_backend(backend)
    dens = np.array(SAME_SCALING).T                                       # (n + 1, B)
    batch = system.with_params({"plant.den": dens})
    assert batch.param_batch == 3 and batch.params["plant.A"].shape == (3, 3, 3)
    res = run(batch)
    # The realisation a batched den gives is exactly a batched A, B override: the same run, bit for bit.
    by_matrices = run(system.with_params({"plant.A": batch.params["plant.A"], "plant.B": batch.params["plant.B"]}))
    np.testing.assert_array_equal(res.x, by_matrices.x)
    for j, den in enumerate(SAME_SCALING):
        ref = run(compile(loop(den=den)).with_backend(backend))
        assert relative(res.x[..., j], ref.x) <= 1e-10


@pytest.mark.parametrize("backend", ["plain", "fused"])
def test_a_batch_of_nums_equals_separate_builds(backend):
    system = compile(loop()).with_backend(backend)
    nums = [[458.0], [0.0, 10.0, 600.0], [1.0, 0.0, 300.0]]
    padded = np.array([np.concatenate([np.zeros(4 - len(n)), n]) for n in nums]).T     # (n + 1, B)
    res = run(system.with_params({"plant.num": padded}))
    for j, num in enumerate(nums):
        ref = run(compile(loop(num=num)).with_backend(backend))
        assert relative(res.x[..., j], ref.x) <= 1e-10
    # (k, B) with k < n + 1 rows is padded: here a batch of one variant.
    res = run(system.with_params({"plant.num": [[20.0], [458.0]]}))
    assert res.x.shape[-1] == 1
    assert relative(res.x[..., 0], run(compile(loop(num=[20.0, 458.0])).with_backend(backend)).x) <= 1e-10


def test_num_and_den_batched_together_and_with_a_grid():
    from blockflow.grid import grid

    system = compile(loop())
    nums = np.array([[458.0], [600.0]])                                   # (k, 1) per point
    dens = np.array(SAME_SCALING[:2])
    g = grid({"plant.num": nums, "plant.den": dens})
    res = simulate(system, SPAN, t_eval=T, params=g, **TIGHT)
    assert res.batch_shape == (2, 2)
    for i, num in enumerate(nums):
        for j, den in enumerate(dens):
            ref = run(compile(loop(num=num, den=den)))
            assert relative(res.x[..., i, j], ref.x) <= 1e-10


def test_a_gain_sweep_of_a_linear_chain_scales_its_output():
    gains = np.array([0.25, 1.0, 2.0, 8.0])
    system = compile(chain())
    res = run(system.with_params({"plant.num": 458.0 * gains[np.newaxis, :]}))   # (1, B): padded
    y = res.signal("sensor.y")[0]                                                # (n_t, B)
    unit = run(system).signal("sensor.y")[0]
    for j, k in enumerate(gains):
        # y(k) = k y(1) exactly; the runs differ by their solver errors, a few rtol = 1e-10 each.
        assert relative(y[:, j], k * unit) <= 1e-8
    assert np.max(np.abs(unit)) > 0.1                                           # something to scale


def test_a_sweep_of_the_truth_plants_pole_in_rohrs_loop():
    # The nonlinear adaptive loop of S4: the plant's first-order pole swept through den, 2 variants.
    from examples import mrac

    loop_diagram = mrac.rohrs_diagram(mrac.TRUTH_PLANT)
    name = "feedback_loop.plant_model"
    system = compile(loop_diagram)
    base = system.params[f"{name}.den"]
    dens = [base, np.poly(np.concatenate([[-1.5], np.roots(base)[np.abs(np.roots(base) + 1) > 1e-6]])).real]
    res = simulate(system, (0, 3), t_eval=[1.0, 2.0, 3.0], params={f"{name}.den": np.array(dens).T}, **TIGHT)
    for j, den in enumerate(dens):
        d = mrac.rohrs_diagram(mrac.TRUTH_PLANT)
        d.replace(name, TransferFunction([458.0], den))
        built = compile(d)
        assert np.array_equal(built.params[f"{name}.A"], system.with_params({f"{name}.den": den}).params[f"{name}.A"])
        ref = simulate(built, (0, 3), t_eval=[1.0, 2.0, 3.0], **TIGHT)
        assert relative(res.x[..., j], ref.x) <= 1e-10


# -- the realisation overridden: num and den follow ----------------------------------------------
def test_a_changed_first_column_of_A_gives_the_coefficients_exactly():
    system = compile(loop())
    A = np.array(system.params["plant.A"])
    A[:, 0] = [-30.0, -15.625, -3.125]                                     # den = s^3 + 30 s^2 + 250 s + 200
    B = np.array([[0.0], [0.25], [2.0]])                                   # b = B * S = [0, 4, 128]
    changed = system.with_params({"plant.A": A, "plant.B": B})
    np.testing.assert_array_equal(changed.params["plant.den"], [1, 30, 250, 200])
    np.testing.assert_array_equal(changed.params["plant.num"], [0, 0, 4, 128])


def test_any_realisation_gives_its_transfer_function(rng):
    system = compile(loop())
    A, B, C = rng.normal(size=(3, 3)), rng.normal(size=(3, 1)), rng.normal(size=(1, 3))
    changed = system.with_params({"plant.A": A, "plant.B": B, "plant.C": C})
    reference = ct.ss2tf(A, B, C, 0)
    np.testing.assert_allclose(changed.params["plant.den"], reference.den[0][0], rtol=1e-12, atol=1e-12)
    num = changed.params["plant.num"]
    assert num[0] == 0
    np.testing.assert_allclose(num[1:], np.trim_zeros(reference.num[0][0], "f")[-3:], rtol=1e-10, atol=1e-12)
    # The same transfer function in the block's own form again when den is set next.
    back = changed.with_params({"plant.den": changed.params["plant.den"]})
    for s in (0.3j, 1 + 2j, -0.5):
        def g(p, s=s):
            return (p["plant.C"] @ np.linalg.solve(s * np.eye(3) - p["plant.A"], p["plant.B"]))[0, 0]

        np.testing.assert_allclose(g(back.params), g(changed.params), rtol=1e-9)


def test_a_batched_realisation_gives_batched_coefficients(rng):
    system = compile(loop())
    B = system.params["plant.B"][..., None] * np.array([1.0, 2.0, 0.5])          # a gain sweep through B
    changed = system.with_params({"plant.B": B})
    assert changed.params["plant.num"].shape == (4, 3) and changed.params["plant.den"].shape == (4,)
    np.testing.assert_array_equal(changed.params["plant.num"][3], [458.0, 916.0, 229.0])
    A = np.stack([system.params["plant.A"] + 0.1 * rng.normal(size=(3, 3)) for _ in range(3)], axis=-1)
    general = system.with_params({"plant.A": A})
    for j in range(3):
        np.testing.assert_allclose(general.params["plant.den"][:, j], np.poly(A[..., j]), rtol=1e-12)
    # Only C batched, the structure kept: num is still one column per variant.
    C = np.repeat(system.params["plant.C"][..., None], 2, axis=-1)
    assert system.with_params({"plant.C": C}).params["plant.num"].shape == (4, 2)


def test_overrides_of_other_blocks_leave_the_coefficients_alone():
    system = compile(loop())
    other = system.with_params({"k.k": 0.7})
    for name in ("num", "den", "A", "B", "C"):
        assert other.params[f"plant.{name}"] is system.params[f"plant.{name}"]


# -- refused ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(("name", "value", "match"), [
    ("den", [1.0, 31.0, 259.0], r"'den': got shape \(3,\), expected \(4,\) or \(4, B\).*degree 3"),
    ("den", [1.0, 31.0, 259.0, 229.0, 1.0], r"'den': got shape \(5,\), expected \(4,\)"),
    ("den", [0.0, 31.0, 259.0, 229.0], r"'den'.*leading coefficient den\[0\] is 0; expected a nonzero"),
    ("den", np.array([[1.0, 0.0], [31, 31], [259, 259], [229, 229]]), r"'den'.*den\[0\] is 0 in batch column\(s\) 1;"),
    ("den", [1.0, np.nan, 259.0, 229.0], r"'den': got .*nan.*expected finite"),
    ("den", "s^3 + 1", r"'den': got a str"),
    ("num", [1.0, 0.0, 0.0, 458.0], r"'num'.*coefficient of s\^3.*not 0; expected 0.*strictly proper"),
    ("num", np.array([[0.0, 1.0], [0, 0], [0, 0], [458, 458]]), r"'num'.*not 0 in batch column\(s\) 1;"),
    ("num", [1.0, 2.0, 3.0, 4.0, 5.0], r"'num': got shape \(5,\), expected \(4,\).*at most 4 coefficients"),
    ("num", [20.0, 458.0], r"'num': got shape \(2,\).*pad a shorter list with leading zeros"),
    ("num", np.ones((5, 2)), r"'num': got shape \(5, 2\).*\(k, B\) with k <= 4"),
    ("num", [np.inf], r"'num': got .*inf.*expected finite"),
    ("num", np.ones((1, 1, 2)), r"'num': got shape \(1, 1, 2\)"),
])
def test_bad_coefficients_are_refused_naming_block_parameter_value_and_expectation(name, value, match):
    system = compile(loop())
    with pytest.raises(ParameterError, match=r"(?s)params: block 'plant': TransferFunction parameter " + match) as e:
        system.with_params({f"plant.{name}": value})
    assert e.value.name == f"plant.{name}" and e.value.block == "plant"
    assert e.value.value is value


@pytest.mark.parametrize(("overrides", "match"), [
    ({"plant.den": SAME_SCALING[0], "plant.A": "old"}, r"overrides of den and of A in one call that describe "
                                                       r"different transfer functions; expected one"),
    ({"plant.num": 916.0, "plant.B": "old"}, r"overrides of num and of B"),
    ({"plant.num": 916.0, "plant.den": DEN, "plant.C": [[1.0, 0.0, 0.0]]}, r"overrides of den and num and of C"),
    ({"plant.den": np.array([DEN, SAME_SCALING[0]]).T, "plant.A": "old"}, r"overrides of den and of A.*functions in batch column\(s\) 1;"),
])
def test_coefficients_and_matrices_that_disagree_are_refused(overrides, match):
    system = compile(loop())
    overrides = {name: system.params[name] if isinstance(value, str) else value for name, value in overrides.items()}
    with pytest.raises(ParameterError, match=r"params: block 'plant': TransferFunction: got " + match) as e:
        system.with_params(overrides)
    assert e.value.block == "plant" and e.value.name.startswith("plant.")


def test_coefficients_and_matrices_that_agree_are_taken_as_given(rng):
    # A system's own parameters passed back, whole or sliced by batch column (as chunks for workers are).
    system = compile(loop())
    plant = [name for name in system.params if name.startswith("plant.")]
    A = np.stack([system.params["plant.A"] + 0.1 * rng.normal(size=(3, 3)) for _ in range(2)], axis=-1)
    for overrides in ({"plant.den": np.array(SAME_SCALING).T}, {"plant.num": [[458.0, 600.0]]}, {"plant.A": A}):
        swept = system.with_params(overrides)
        again = system.with_params({name: swept.params[name] for name in plant})
        for name in plant:
            np.testing.assert_array_equal(again.params[name], swept.params[name])
        column = system.with_params({name: swept.params[name][..., 1:2] if swept.params[name].ndim >
                                     system.params[name].ndim else swept.params[name] for name in plant})
        np.testing.assert_array_equal(column.params["plant.A"], swept.params["plant.A"][..., 1:2]
                                      if swept.params["plant.A"].ndim == 3 else swept.params["plant.A"])


def test_a_batch_of_coefficients_must_match_the_other_batches():
    system = compile(loop())
    with pytest.raises(ParameterError, match=r"different batch sizes \[2, 3\]"):
        system.with_params({"plant.den": np.array(SAME_SCALING).T, "k.k": [0.5, 0.6]})


def test_the_block_check_applies_outside_a_system():
    block = TransferFunction(NUM, DEN)
    np.testing.assert_array_equal(block.check_param_value("num", 2.0), [0, 0, 0, 2.0])
    with pytest.raises(ParameterError, match=r"'num': got shape \(1, 2\)"):
        block.check_param_value("num", [[1.0, 2.0]])                      # no batch axis without batch=True
    assert block.check_param_value("num", [[1.0, 2.0]], batch=True).shape == (4, 2)


# -- the hook is general -----------------------------------------------------------------------------
class Mirror(Block):
    """y = (k - m) u with m = -k declared as a parameter that follows k."""

    def __init__(self, k=1.0):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1)
        self.add_param("k", k)
        self.add_param("m", -k)

    def output(self, t, x, u, p):
        return {"y": (p["k"] - p["m"]) * u["u"]}

    def derived_params(self, p, changed):
        if changed == {"k"}:
            return {"m": -p["k"]}
        return {}


def test_derived_parameters_follow_an_override_and_its_batch():
    d = Diagram()
    d.add("c", Constant(1.0))
    d.add("g", Mirror(1.0))
    d.connect("c.y", "g.u")
    system = compile(d)
    one = system.with_params({"g.k": 3.0})
    assert float(one.params["g.m"]) == -3.0
    batch = system.with_params({"g.k": [1.0, 2.0]})
    assert batch.param_batch == 2
    np.testing.assert_array_equal(batch.params["g.m"], [-1.0, -2.0])
    np.testing.assert_array_equal(batch.signals(0.0, np.zeros((0, 2)))["g.y"], [[2.0, 4.0]])
    assert float(system.with_params({"g.m": 5.0}).params["g.k"]) == 1.0     # nothing follows from m
