"""Shaper families, impulse sequences and sensitivity measures against analytic cases."""

import math

import numpy as np
import pytest
from scipy.optimize import least_squares, minimize_scalar

from pkm_shaper.sensitivity import (
    insensitivity_band,
    insensitivity_width,
    residual_vibration,
    sensitivity_curve,
)
from pkm_shaper.shapers import (
    SHAPERS,
    ImpulseSequence,
    ShaperError,
    design,
    ei,
    ei2,
    ei3,
    from_pole,
    mzv,
    multi_mode,
    residual_phasor,
    si,
    zv,
    zvd,
    zvdd,
)

FAMILIES = ["zv", "zvd", "zvdd", "mzv", "ei", "ei2", "ei3", "si"]
POLES = [(1.0, 0.0), (2 * math.pi * 2.66, 0.05), (10.0, 0.2)]
ZERO_AT_POLE = ["zv", "zvd", "zvdd", "mzv", "ei2"]


def _k(zeta):
    return math.exp(-zeta * math.pi / math.sqrt(1 - zeta * zeta))


def _v(seq, ratio, omega_n, zeta):
    return float(residual_vibration(seq, ratio * omega_n, zeta))


def _extrema(seq, omega_n, zeta, lo, hi, n=20001):
    """Refined local maxima and minima of V(r), r = omega / omega_n in (lo, hi)."""
    r = np.linspace(lo, hi, n)
    v = residual_vibration(seq, r * omega_n, zeta)
    out = {"max": [], "min": []}
    idx = np.flatnonzero((v[1:-1] >= v[:-2]) & (v[1:-1] > v[2:])) + 1
    for i in idx:
        res = minimize_scalar(lambda x: -_v(seq, x, omega_n, zeta), bounds=(r[i - 1], r[i + 1]),
                              method="bounded", options={"xatol": 1e-12})
        out["max"].append((float(res.x), -float(res.fun)))

    def z_parts(x):
        z = residual_phasor(seq.amplitudes, seq.times, x * omega_n, zeta)
        return np.concatenate((z.real, z.imag))

    # Minima: least squares on (Re Z, Im Z), which converges to a true zero of V = |Z|.
    idx = np.flatnonzero((v[1:-1] <= v[:-2]) & (v[1:-1] < v[2:])) + 1
    for i in idx:
        res = least_squares(z_parts, [r[i]], bounds=(r[i - 1], r[i + 1]), xtol=1e-15,
                            ftol=1e-15, gtol=1e-15)
        out["min"].append((float(res.x[0]), _v(seq, res.x[0], omega_n, zeta)))
    return out


# --------------------------------------------------------------------------- registry table
def test_registry_has_exactly_the_documented_families():
    assert list(SHAPERS) == FAMILIES
    for name, fam in SHAPERS.items():
        assert fam.name == name
        assert fam.zeta_range[0] == 0.0 and 0.0 < fam.zeta_range[1] <= 1.0
        assert fam.description and fam.label


@pytest.mark.parametrize("omega_n, zeta", POLES)
@pytest.mark.parametrize("name", FAMILIES)
def test_every_family_gives_a_valid_normalised_sequence(name, omega_n, zeta):
    seq = design(name, omega_n, zeta)
    assert isinstance(seq, ImpulseSequence)
    assert abs(seq.amplitudes.sum() - 1.0) <= 1e-12
    assert np.all(seq.amplitudes > 0)
    assert seq.times[0] == 0.0
    assert np.all(np.diff(seq.times) > 0)
    if SHAPERS[name].n_impulses is not None:
        assert len(seq) == SHAPERS[name].n_impulses
    assert seq.duration == seq.times[-1]


@pytest.mark.parametrize("omega_n, zeta", POLES)
@pytest.mark.parametrize("name", ZERO_AT_POLE)
def test_residual_vibration_vanishes_at_the_design_pole(name, omega_n, zeta):
    assert _v(design(name, omega_n, zeta), 1.0, omega_n, zeta) <= 1e-12


@pytest.mark.parametrize("spacing", [1 / 3, 0.3, 0.45, 0.5])
@pytest.mark.parametrize("zeta", [0.0, 0.05, 0.2])
def test_mzv_spacing_option_keeps_zero_vibration(spacing, zeta):
    seq = mzv(3.0, zeta, spacing=spacing)
    assert _v(seq, 1.0, 3.0, zeta) <= 1e-12
    omega_d = 3.0 * math.sqrt(1 - zeta**2)
    np.testing.assert_allclose(seq.times, np.arange(3) * spacing * 2 * math.pi / omega_d)
    if zeta == 0.0 and spacing == 1 / 3:
        np.testing.assert_allclose(seq.amplitudes, [1 / 3] * 3, atol=1e-15)


def test_mzv_default_is_klipper_three_eighths_spacing():
    seq = mzv(2 * math.pi, 0.0)
    np.testing.assert_allclose(seq.times, [0.0, 0.375, 0.75], atol=1e-15)
    a1 = 1 - 1 / math.sqrt(2)
    np.testing.assert_allclose(seq.amplitudes, [a1, math.sqrt(2) - 1, a1], atol=1e-15)


def _dz(seq, omega_n, zeta, order):
    """Finite-difference d^k Z / dr^k at r = 1 (Z is smooth, unlike V = |Z|)."""
    h = 1e-3
    z = residual_phasor(seq.amplitudes, seq.times, omega_n * np.array([1 - h, 1, 1 + h]),
                        zeta)
    return abs((z[2] - z[0]) / (2 * h)) if order == 1 else abs((z[2] - 2 * z[1] + z[0]) / h**2)


@pytest.mark.parametrize("zeta", [0.0, 0.05, 0.2])
def test_zvd_and_zvdd_have_zero_frequency_derivative_at_the_pole(zeta):
    assert _dz(zvd(4.0, zeta), 4.0, zeta, 1) < 1e-5
    assert _dz(zvdd(4.0, zeta), 4.0, zeta, 1) < 1e-5
    assert _dz(zvdd(4.0, zeta), 4.0, zeta, 2) < 1e-4
    # ...and the check discriminates: ZV and ZVD do not have those zeros.
    assert _dz(zv(4.0, zeta), 4.0, zeta, 1) > 0.5
    assert _dz(zvd(4.0, zeta), 4.0, zeta, 2) > 0.5


def test_zv_amplitudes_are_not_the_papers_swapped_ones():
    zeta, omega_n = 0.1, 5.0
    k = _k(zeta)
    seq = zv(omega_n, zeta)
    np.testing.assert_allclose(seq.amplitudes, [1 / (1 + k), k / (1 + k)], rtol=1e-15)
    np.testing.assert_allclose(seq.amplitudes, [0.5783, 0.4217], atol=1e-4)
    assert seq.amplitudes[0] > seq.amplitudes[1]
    np.testing.assert_allclose(seq.times, [0.0, math.pi / (omega_n * math.sqrt(0.99))])
    # The paper's eq. (11) amplitudes at the right times leave 1 - K = 27 % of the vibration.
    swapped = ImpulseSequence(seq.amplitudes[::-1], seq.times)
    np.testing.assert_allclose(_v(swapped, 1.0, omega_n, zeta), 1 - k, rtol=1e-12)


@pytest.mark.parametrize("order, fam", [(2, zvd), (3, zvdd)])
def test_zvd_and_zvdd_are_binomial_powers_of_zv(order, fam):
    zeta, omega_n = 0.15, 7.0
    k = _k(zeta)
    a = np.array([math.comb(order, i) * k**i for i in range(order + 1)]) / (1 + k) ** order
    seq = fam(omega_n, zeta)
    np.testing.assert_allclose(seq.amplitudes, a, rtol=1e-14)
    t_d = 2 * math.pi / (omega_n * math.sqrt(1 - zeta**2))
    np.testing.assert_allclose(seq.times, np.arange(order + 1) * t_d / 2, rtol=1e-14)


def test_move_a_mean_multi_mode_zv_matches_the_reference_case():
    # public_cases.json, move A, design "mean": modes and the reference impulse list.
    modes = [(2 * math.pi * 0.49618600794784906, 0.03117628634766039),
             (2 * math.pi * 2.6622660043844255, 0.167275106425519)]
    seq = multi_mode("zv", modes)
    np.testing.assert_allclose(
        seq.times, [0.0, 0.19049394336021874, 1.0081766907391352, 1.1986706340993538],
        atol=1e-9)
    np.testing.assert_allclose(
        seq.amplitudes,
        [0.33051944566214564, 0.19395867682115853, 0.2996678424123291, 0.17585403510436673],
        atol=1e-9)


# --------------------------------------------------------------------------- EI family
# What is asserted (Singhose et al. 1996, 1997): EI and 3-hump EI have a hump of height
# exactly V_tol *at* omega_n (so V(omega_n) = V_tol, not 0); 2-hump EI has a zero at omega_n.
# Every hump between the outermost zeros has height V_tol, the zeros are exact, and V stays
# <= V_tol between the outermost zeros.
EI_SHAPE = {"ei": (1, 2), "ei2": (2, 3), "ei3": (3, 4)}


@pytest.mark.parametrize("v_tol", [0.05, 0.1])
@pytest.mark.parametrize("zeta", [0.0, 0.05, 0.2])
@pytest.mark.parametrize("name", ["ei", "ei2", "ei3"])
def test_ei_family_meets_its_defining_constraints(name, zeta, v_tol):
    omega_n = 3.0
    seq = design(name, omega_n, zeta, v_tol=v_tol)
    v1 = _v(seq, 1.0, omega_n, zeta)
    if name == "ei2":
        assert v1 <= 1e-12
    else:
        assert abs(v1 - v_tol) <= 1e-12
    ext = _extrema(seq, omega_n, zeta, 0.3, 3.0)
    zeros = np.array([r for r, v in ext["min"] if v <= 1e-10])
    n_humps, n_zeros = EI_SHAPE[name]
    below = np.sort(zeros[zeros < 1 - 1e-6])[::-1][:n_zeros // 2]  # nearest omega_n first
    above = np.sort(zeros[zeros > 1 + 1e-6])[:n_zeros // 2]
    assert below.size == above.size == n_zeros // 2
    lo_z, hi_z = below[-1], above[-1]
    humps = [(r, v) for r, v in ext["max"] if lo_z < r < hi_z]
    assert len(humps) == n_humps
    for _, v in humps:
        assert abs(v - v_tol) <= 1e-9
    r = np.linspace(lo_z, hi_z, 20001)
    assert residual_vibration(seq, r * omega_n, zeta).max() <= v_tol + 1e-9


@pytest.mark.parametrize("v_tol", [0.01, 0.05, 0.2])
def test_ei_family_undamped_closed_forms(v_tol):
    v = v_tol
    half = math.pi  # omega_n = 1: T/2 = pi
    np.testing.assert_allclose(ei(1.0, 0.0, v_tol=v).amplitudes,
                               [(1 + v) / 4, (1 - v) / 2, (1 + v) / 4], atol=1e-12)
    np.testing.assert_allclose(ei(1.0, 0.0, v_tol=v).times, np.arange(3) * half, atol=1e-10)
    x = (v * v * (math.sqrt(1 - v * v) + 1)) ** (1 / 3)
    a1 = (3 * x * x + 2 * x + 3 * v * v) / (16 * x)
    np.testing.assert_allclose(ei2(1.0, 0.0, v_tol=v).amplitudes,
                               [a1, 0.5 - a1, 0.5 - a1, a1], atol=1e-12)
    a1 = (1 + 3 * v + 2 * math.sqrt(2 * v * (v + 1))) / 16
    a2 = (1 - v) / 4
    np.testing.assert_allclose(ei3(1.0, 0.0, v_tol=v).amplitudes,
                               [a1, a2, 1 - 2 * (a1 + a2), a2, a1], atol=1e-12)
    np.testing.assert_allclose(ei3(1.0, 0.0, v_tol=v).times, np.arange(5) * half, atol=1e-10)


def test_damped_ei_agrees_with_singhoses_curve_fit():
    # Singhose's damped EI curve fit (V_tol = 5 %), accurate to about 1e-3 for zeta <= 0.2.
    v, z = 0.05, 0.1
    a1 = 0.24968 + 0.24961 * v + (0.80008 + 1.23328 * v) * z + (0.49599 + 3.17316 * v) * z * z
    a3 = 0.25149 + 0.21474 * v + (-0.83249 + 1.41498 * v) * z + (0.85181 - 4.90094 * v) * z * z
    t2 = 0.4999 + (0.46159 + 8.57843 * v) * v * z + (4.26169 - 108.644 * v) * v * z * z \
        + (1.75601 + 336.989 * v) * v * z**3
    seq = ei(1.0, z)
    t_d = 2 * math.pi / math.sqrt(1 - z * z)
    np.testing.assert_allclose(seq.amplitudes, [a1, 1 - a1 - a3, a3], atol=2e-3)
    np.testing.assert_allclose(seq.times[1:] / t_d, [t2, 1.0], atol=5e-3)


@pytest.mark.parametrize("name", ["ei", "ei2", "ei3"])
def test_ei_family_near_the_top_of_its_zeta_range(name):
    zeta = SHAPERS[name].zeta_range[1] - 0.01
    seq = design(name, 2.0, zeta)
    assert np.all(seq.amplitudes > 0)
    assert _v(seq, 1.0, 2.0, zeta) <= 0.05 + 1e-12


# --------------------------------------------------------------------------- SI
@pytest.mark.parametrize("zeta", [0.0, 0.05, 0.2])
def test_si_keeps_vibration_below_tolerance_over_the_band(zeta):
    omega_n, band, v_tol = 6.0, (0.7, 1.3), 0.05
    seq = si(omega_n, zeta, band=band, v_tol=v_tol)
    r = np.linspace(band[0], band[1], 20001)
    assert residual_vibration(seq, r * omega_n, zeta).max() <= v_tol + 1e-9
    assert np.all(seq.amplitudes >= 0) and abs(seq.amplitudes.sum() - 1) <= 1e-12
    # ...and it is short: 2-hump EI covers this band too, SI must not be longer.
    two_hump = ei2(omega_n, zeta)
    lo, hi = insensitivity_band(two_hump, omega_n, zeta, v_tol)
    if lo <= band[0] and hi >= band[1]:
        assert seq.duration <= two_hump.duration * (1 + 1e-9)


def test_si_grid_search_finds_the_shortest_feasible_grid_from_any_guess():
    """The SI design's LP grid search starts at the last design's grid (fewer LPs); the answer
    must be the smallest feasible grid whatever the guess, so designs do not depend on the
    order they are made in (the studies' workers make them in different orders)."""
    from pkm_shaper.shapers import ShaperError, _si_shortest_grid

    for answer in (1, 2, 7, 16, 17, 33, 500):
        calls = []

        def ok(m, answer=answer, calls=calls):
            calls.append(m)
            return m >= answer

        for guess in (1, 2, 6, 7, 8, 16, 40, 1000, 5000):
            for step in (1, 16):
                calls.clear()
                assert _si_shortest_grid(ok, guess, 0.7, 1.3, 0.05, step=step) == answer
        calls.clear()
        _si_shortest_grid(ok, answer, 0.7, 1.3, 0.05)
        assert len(calls) <= 2                      # a right guess costs two LPs
    with pytest.raises(ShaperError, match="no SI shaper shorter than 40 damped periods"):
        _si_shortest_grid(lambda m: False, 16, 0.7, 1.3, 0.05)


def test_si_designs_are_the_same_in_any_order():
    from pkm_shaper.shapers import _SI_GRID_GUESS, _si_normalised

    cases = [(0.02, 0.7, 1.3), (0.15, 0.7, 1.3), (0.08, 0.8, 1.25), (0.3, 0.7, 1.3)]
    designs = []
    for order in (cases, cases[::-1]):
        _si_normalised.cache_clear()
        _SI_GRID_GUESS.clear()
        designs.append({c: _si_normalised(c[0], c[1], c[2], 0.05, None) for c in order})
    assert designs[0] == designs[1]


def test_si_on_a_narrow_band_is_shorter_than_ei():
    seq = si(1.0, 0.0, band=(0.9, 1.1))
    r = np.linspace(0.9, 1.1, 20001)
    assert residual_vibration(seq, r, 0.0).max() <= 0.05 + 1e-9
    assert seq.duration < ei(1.0, 0.0).duration


def test_si_with_fixed_impulse_count_and_asymmetric_band():
    seq = si(2.0, 0.1, band=(0.75, 1.2), v_tol=0.03, n_impulses=5)
    assert len(seq) == 5
    r = np.linspace(0.75, 1.2, 20001)
    assert residual_vibration(seq, r * 2.0, 0.1).max() <= 0.03 + 1e-9


@pytest.mark.parametrize("kwargs", [{"band": (1.2, 0.8)}, {"band": (0.0, 1.2)},
                                    {"v_tol": 0.0}, {"v_tol": 1.5}, {"n_impulses": 1},
                                    {"band": "wide"}])
def test_si_rejects_bad_options(kwargs):
    with pytest.raises(ShaperError):
        si(1.0, 0.0, **kwargs)


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("name", FAMILIES)
@pytest.mark.parametrize("omega_n, zeta, needle", [
    (1.0, 1.0, "zeta = 1.0"), (1.0, 1.2, "zeta = 1.2"), (1.0, -0.1, "zeta = -0.1"),
    (1.0, float("nan"), "zeta = nan"), (0.0, 0.1, "omega_n = 0.0"),
    (-2.0, 0.1, "omega_n = -2.0"), (float("nan"), 0.1, "omega_n = nan"),
    (float("inf"), 0.1, "omega_n = inf")])
def test_bad_pole_raises_shaper_error_naming_the_value(name, omega_n, zeta, needle):
    with pytest.raises(ShaperError, match=needle.replace(".", r"\.")) as info:
        design(name, omega_n, zeta)
    assert isinstance(info.value, ValueError)


def test_error_message_names_family_and_range():
    with pytest.raises(ShaperError, match=r"zeta = 1\.2: ZV needs 0 <= zeta < 1"):
        zv(1.0, 1.2)
    with pytest.raises(ShaperError, match=r"zeta = 0\.6: EI needs 0 <= zeta < 0\.5"):
        ei(1.0, 0.6)


@pytest.mark.parametrize("bad", [{"v_tol": 0.0}, {"v_tol": 0.5}, {"v_tol": float("nan")}])
def test_ei_rejects_bad_tolerance(bad):
    with pytest.raises(ShaperError, match="v_tol"):
        ei(1.0, 0.1, **bad)


def test_unknown_family_and_mzv_spacing_are_rejected():
    with pytest.raises(ShaperError, match="'zvx'"):
        design("zvx", 1.0, 0.1)
    with pytest.raises(ShaperError, match="spacing = 0.2"):
        mzv(1.0, 0.1, spacing=0.2)


# --------------------------------------------------------------------------- sequences
def test_impulse_sequence_validates_its_arrays():
    with pytest.raises(ShaperError, match="lengths"):
        ImpulseSequence([0.5, 0.5], [0.0])
    with pytest.raises(ShaperError, match="sorted"):
        ImpulseSequence([0.5, 0.5], [1.0, 0.0])
    with pytest.raises(ShaperError, match="finite"):
        ImpulseSequence([0.5, float("nan")], [0.0, 1.0])
    with pytest.raises(ShaperError, match="finite"):
        ImpulseSequence([0.5, 0.5], [0.0, float("inf")])
    with pytest.raises(ShaperError, match="sum to 0.9"):
        ImpulseSequence([0.5, 0.4], [0.0, 1.0])
    with pytest.raises(ShaperError, match="at least one"):
        ImpulseSequence([], [])
    assert len(ImpulseSequence([0.5, 0.4], [0.0, 1.0], normalised=False)) == 2
    ImpulseSequence([0.5, 0.5 + 5e-10], [0.0, 1.0])  # within SUM_TOL


def test_impulse_sequence_is_immutable_hashable_and_round_trips():
    seq = zvd(2.0, 0.1)
    with pytest.raises(ValueError):
        seq.amplitudes[0] = 1.0
    d = seq.to_dict()
    assert set(d) == {"times_s", "amplitudes"} and isinstance(d["times_s"][0], float)
    back = ImpulseSequence.from_dict(d)
    assert back == seq and hash(back) == hash(seq)
    assert back != zvd(2.0, 0.11)
    moved = seq.shifted(0.25)
    np.testing.assert_allclose(moved.times, seq.times + 0.25)
    assert moved.duration == pytest.approx(seq.duration)
    assert len(moved) == 3


def test_convolving_zv_with_itself_merges_into_zvd():
    a = zv(3.0, 0.1)
    c = a.convolve(a)
    b = zvd(3.0, 0.1)
    assert len(c) == 3
    np.testing.assert_allclose(c.amplitudes, b.amplitudes, rtol=1e-14)
    np.testing.assert_allclose(c.times, b.times, rtol=1e-14)


def test_two_mode_zv_cancels_both_modes_and_v_multiplies():
    m1, m2 = (3.1, 0.03), (16.7, 0.17)
    c = multi_mode("zv", [m1, m2])
    assert len(c) == 4
    assert abs(c.amplitudes.sum() - 1) <= 1e-12 and np.all(np.diff(c.times) > 0)
    assert _v(c, 1.0, *m1) <= 1e-12
    assert _v(c, 1.0, *m2) <= 1e-12
    # V of a convolution is the product of the factors' V (same zeta).
    w = np.linspace(1.0, 30.0, 301)
    np.testing.assert_allclose(residual_vibration(c, w, 0.1),
                               residual_vibration(zv(*m1), w, 0.1)
                               * residual_vibration(zv(*m2), w, 0.1), atol=1e-14)


def test_multi_mode_accepts_complex_poles():
    poles = [complex(-0.03 * 3.1, 3.1 * math.sqrt(1 - 0.03**2)),
             complex(-0.17 * 16.7, -16.7 * math.sqrt(1 - 0.17**2))]
    a = multi_mode("ei", poles)
    b = multi_mode("ei", [(3.1, 0.03), (16.7, 0.17)])
    np.testing.assert_allclose(a.amplitudes, b.amplitudes, atol=1e-12)
    np.testing.assert_allclose(a.times, b.times, rtol=1e-12)
    with pytest.raises(ShaperError, match="empty"):
        multi_mode("zv", [])


@pytest.mark.parametrize("omega_n, zeta", [(1.0, 0.0), (12.3, 0.167), (0.4, 0.9)])
def test_from_pole_inverts_the_pole_formula(omega_n, zeta):
    s = complex(-zeta * omega_n, omega_n * math.sqrt(1 - zeta**2))
    for pole in (s, s.conjugate()):
        w, z = from_pole(pole)
        assert w == pytest.approx(omega_n, rel=1e-14)
        assert z == pytest.approx(zeta, abs=1e-14)
    with pytest.raises(ShaperError):
        from_pole(0j)


# --------------------------------------------------------------------------- sensitivity
def test_residual_vibration_matches_textbook_formula_and_keeps_shape():
    seq = multi_mode("zvd", [(2.0, 0.05), (9.0, 0.2)])
    zeta = 0.12
    w = np.linspace(0.1, 20.0, 60).reshape(6, 10)
    t, a = seq.times, seq.amplitudes
    ref = np.empty_like(w)
    for idx, om in np.ndenumerate(w):
        wd = om * math.sqrt(1 - zeta**2)
        c = sum(ai * math.exp(zeta * om * ti) * math.cos(wd * ti) for ai, ti in zip(a, t))
        s = sum(ai * math.exp(zeta * om * ti) * math.sin(wd * ti) for ai, ti in zip(a, t))
        ref[idx] = math.exp(-zeta * om * t[-1]) * math.hypot(c, s)
    v = residual_vibration(seq, w, zeta)
    assert v.shape == w.shape
    np.testing.assert_allclose(v, ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(residual_vibration(seq.shifted(3.0), w, zeta), v, atol=1e-13)
    assert float(residual_vibration(ImpulseSequence([1.0], [0.0]), 5.0, 0.1)) == 1.0


def test_sensitivity_curve_default_grid():
    r, v = sensitivity_curve(zv(2.0, 0.0), 2.0, 0.0)
    assert r.shape == (501,) and r[0] == 0.5 and r[-1] == 1.5
    np.testing.assert_allclose(v, np.abs(np.cos(np.pi * r / 2)), atol=1e-14)
    with pytest.raises(ShaperError):
        residual_vibration(zv(2.0, 0.0), 1.0, 1.0)


def test_insensitivity_widths_match_the_literature_at_zero_damping():
    # 5 % widths: exact for ZV, ZVD and EI, Singhose et al. for the multi-hump shapers.
    v = 0.05
    exact = {"zv": 4 * math.asin(v) / math.pi,
             "zvd": 4 * math.asin(math.sqrt(v)) / math.pi,
             "ei": 2 * (1 - math.acos((3 * v - 1) / (1 + v)) / math.pi)}
    for name, width in exact.items():
        assert insensitivity_width(design(name, 5.0, 0.0), 5.0, 0.0, v) == \
            pytest.approx(width, abs=1e-9)
    literature = {"zv": 0.06, "zvd": 0.29, "ei": 0.40, "ei2": 0.73, "ei3": 0.96}
    for name, width in literature.items():
        got = insensitivity_width(design(name, 5.0, 0.0), 5.0, 0.0, v)
        assert got == pytest.approx(width, rel=0.07), name


def test_insensitivity_band_edges_are_where_v_equals_the_tolerance():
    seq = ei(4.0, 0.1)
    lo, hi = insensitivity_band(seq, 4.0, 0.1, 0.05)
    assert lo < 0.9 < 1.1 < hi
    for r in (lo, hi):
        assert _v(seq, r, 4.0, 0.1) == pytest.approx(0.05, abs=1e-9)
    # Outside V(omega_n) > v_tol there is no band.
    assert insensitivity_width(zv(4.0, 0.1), 4.5, 0.1, 0.05) == 0.0


def test_the_plain_family_names_are_the_table_s():
    from pkm_shaper.names import FAMILIES
    assert FAMILIES == ("none", *SHAPERS)


def test_ei_designs_from_the_kept_regular_path_equal_the_full_continuation_bit_for_bit():
    """_ei_normalised keeps the zeta-continuation's regular path; in any order of requests each
    design is exactly the one the full continuation from zeta = 0 gives."""
    from pkm_shaper import shapers as sh

    rng = np.random.default_rng(5)
    zetas = [0.25, 0.0, 0.02, 0.04, *rng.uniform(0.0, 0.25, 5).tolist(), 0.07]
    for kind in ("ei", "ei2", "ei3"):
        sh._EI_PATHS.clear()
        sh._ei_normalised.cache_clear()
        x0, solve, _ = sh._ei_problem(kind, 0.05)
        for zeta in zetas:
            a, tau, free = sh._ei_normalised(kind, zeta, 0.05)
            n = len(a)
            x_full, z_full = sh._ei_continuation(x0, zeta, solve)
            assert z_full == zeta
            assert tuple(x_full[:n].tolist()) == a
            assert tuple(np.concatenate(([0.0], x_full[n:2 * n - 1])).tolist()) == tau
            assert tuple(x_full[2 * n - 1:].tolist()) == free
        assert len(sh._EI_PATHS[(kind, 0.05)]) >= 12          # the path up to 0.25 was kept
    # where the path fails (3-hump EI beyond zeta ~ 0.2755) the full continuation decides, as before
    x0, solve, _ = sh._ei_problem("ei3", 0.05)
    x_full, z_full = sh._ei_continuation(x0, 0.3, solve)
    with pytest.raises(sh.ShaperError, match=f"continuation stopped at zeta = {z_full:.4g}"):
        sh._ei_normalised("ei3", 0.3, 0.05)


def test_a_design_cache_snapshot_seeds_another_process_with_the_same_designs(monkeypatch):
    """design_cache() / seed_design_cache(): a study's workers get the main process's SI and EI
    designs bit for bit without solving them (here the solvers are made to fail after the seed)."""
    import pickle

    from pkm_shaper import shapers as sh

    sh._si_normalised.cache_clear()           # the snapshot holds only what this test makes (a design
    sh._ei_normalised.cache_clear()           # another test made in this process would be in it)
    sh._EI_PATHS.clear()
    made = {("si", z): si(3.0, z) for z in (0.03, 0.11)}
    made.update({(k, z): sh.design(k, 3.0, z) for k in ("ei", "ei2", "ei3") for z in (0.05, 0.13)})
    snapshot = pickle.loads(pickle.dumps(sh.design_cache()))        # as a Dask worker receives it
    assert len(snapshot["si"]) >= 2 and len(snapshot["ei"]) >= 6 and snapshot["ei_paths"]
    sh._si_normalised.cache_clear()
    sh._ei_normalised.cache_clear()
    sh._EI_PATHS.clear()
    sh.seed_design_cache(snapshot)
    sh.seed_design_cache(snapshot)                                   # idempotent

    def no_solver(*a, **k):
        raise AssertionError("solved again")

    monkeypatch.setattr(sh, "_si_lp", no_solver)
    monkeypatch.setattr("scipy.optimize.root", no_solver)
    for (kind, z), seq in made.items():
        again = si(3.0, z) if kind == "si" else sh.design(kind, 3.0, z)
        np.testing.assert_array_equal(again.amplitudes, seq.amplitudes)
        np.testing.assert_array_equal(again.times, seq.times)
    with pytest.raises(AssertionError, match="solved again"):       # a design it does not hold
        si(3.0, 0.2)
