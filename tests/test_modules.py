"""carve.modules: optimized codes stay readable, within budget, and darker under AO."""

from __future__ import annotations

import math

import numpy as np
import pytest

from carve.modules import (
    AOModel,
    NeighbourhoodModel,
    blob_stats,
    fit_neighbourhood_model,
    module_energy,
    optimize,
)
from carve.pockets import connector_volume
from carve.qr import ECC_LEVELS, encode, read_codewords, to_image
from sim.errors import InputError

#: Monte Carlo tolerance of AO with 256 stratified rays (standard error <= 0.5 / 16).
AO_TOL = 0.03
#: Relative volume tolerance of the manifold boolean.
VOLUME_RTOL = 1e-9

PAYLOADS = ("https://example.org/shadowqr", "HELLO WORLD 42", "31415926535897932384", "shadow-qr: carved, not printed")
DECODE_CASES = [(v, e, PAYLOADS[(v + i) % len(PAYLOADS)]) for v in (2, 3, 4, 6) for i, e in enumerate(ECC_LEVELS)]
DECODE_CASES += [(1, "L", "HI"), (1, "H", "12345"), (10, "M", PAYLOADS[0]), (9, "H", PAYLOADS[3] * 2)]


@pytest.fixture(scope="module")
def proxy():
    return NeighbourhoodModel()


def _read_all(matrix):
    from carve.decoders import decode

    img = to_image(matrix)
    return decode(img, "zxing-cpp").text, decode(img, "zbar").text


def _errors(result):
    sym = result.symbol
    got = read_codewords(result.matrix, sym.version, sym.ecc, sym.mask)
    return tuple(int(np.sum(g != c)) for g, c in zip(got, sym.codewords))


@pytest.mark.parametrize("version,ecc,payload", DECODE_CASES)
def test_optimized_code_decodes_and_keeps_budget(version, ecc, payload, proxy):
    version = max(version, encode(payload, ecc=ecc).version)
    sym = encode(payload, version=version, ecc=ecc)
    res = optimize(sym, proxy, reserve=0 if version == 3 else 1)
    assert _read_all(res.matrix) == (payload, payload)
    assert _read_all(res.symbol.matrix) == (payload, payload)
    used = _errors(res)
    assert used == res.budget_used
    assert all(u <= b for u, b in zip(used, res.budget))
    assert res.budget == tuple(max(b.max_errors - (0 if version == 3 else 1), 0) for b in sym.blocks)


@pytest.mark.parametrize("version,ecc,payload", [(2, "L", "HELLO"), (4, "H", "https://example.org/x"),
                                                  (6, "M", "0123456789" * 2)])
def test_whole_budget_spent_still_decodes(version, ecc, payload, proxy):
    """lam = 0, reserve = 0: every block spends all it survives, and both decoders still read it."""
    res = optimize(encode(payload, version=version, ecc=ecc), proxy, lam=0.0, reserve=0)
    assert res.budget_used == tuple(b.max_errors for b in res.symbol.blocks)
    assert _read_all(res.matrix) == (payload, payload)


def test_flips_are_black_data_modules_turned_white(proxy):
    sym = encode(PAYLOADS[0], version=4, ecc="H")
    res = optimize(sym, proxy, lam=0.02)
    assert len(res.flipped) > 0
    r, c = res.flipped.T
    assert np.all(res.symbol.matrix[r, c]) and not np.any(res.matrix[r, c])
    assert np.all(res.symbol.codeword_map[r, c, 0] >= 0)
    changed = res.symbol.matrix != res.matrix
    assert int(changed.sum()) == len(res.flipped)
    assert np.array_equal(res.matrix[sym.function_mask], res.symbol.matrix[sym.function_mask])


def test_steps_lower_the_energy(proxy):
    sym = encode(PAYLOADS[0], version=4, ecc="M")
    res = optimize(sym, proxy)
    names = [s.step for s in res.stages]
    assert names == ["original", "mask", "padding", "flips"]
    energies = [s.energy for s in res.stages]
    assert all(b <= a for a, b in zip(energies, energies[1:]))
    assert energies[-1] < energies[0]
    assert res.energy_after <= res.energy_before
    assert res.energy_before == pytest.approx(0.9)  # (1 - lam) * 1 + lam * 0
    # padding changes only padding codewords
    fixed = res.symbol.n_fixed_data
    stream_new = np.concatenate([res.symbol.data_codewords(k) for k in range(len(sym.blocks))])
    stream_old = np.concatenate([sym.data_codewords(k) for k in range(len(sym.blocks))])
    assert np.array_equal(stream_new[:fixed], stream_old[:fixed])
    assert res.stages[2].blobs.mean_size < res.stages[0].blobs.mean_size


@pytest.mark.parametrize("search", ["module", "codeword"])
def test_both_searches_decode_within_budget(search, proxy):
    payload = PAYLOADS[3]
    res = optimize(encode(payload, version=5, ecc="M"), proxy, search=search, lam=0.05)
    assert len(res.flipped) > 0
    assert _read_all(res.matrix) == (payload, payload)
    assert _errors(res) == res.budget_used
    assert all(u <= b for u, b in zip(res.budget_used, res.budget))
    assert res.energy_after < res.energy_before


def test_lower_lam_spends_more(proxy):
    sym = encode(PAYLOADS[1], version=5, ecc="Q")
    spent = [sum(optimize(sym, proxy, lam=lam, steps=("flips",), search="module").budget_used) for lam in (0.1, 0.01)]
    assert spent[1] >= spent[0]


def test_seeded_and_deterministic(proxy):
    sym = encode(PAYLOADS[2], version=3, ecc="L")
    a, b = optimize(sym, proxy, seed=4), optimize(sym, proxy, seed=4)
    assert np.array_equal(a.matrix, b.matrix) and np.array_equal(a.flipped, b.flipped)


def test_steps_subset(proxy):
    sym = encode(PAYLOADS[0], version=4, ecc="M")
    res = optimize(sym, proxy, steps=("flips",))
    assert res.symbol is sym and [s.step for s in res.stages] == ["original", "flips"]
    res = optimize(sym, proxy, steps=("mask",))
    assert len(res.flipped) == 0 and np.array_equal(res.matrix, res.symbol.matrix)


def test_energy_definition():
    m = np.array([[True, False], [True, True]])
    inten = np.array([[0.5, 1.0], [0.25, 1.0]])
    ref = np.array([[1.0, 1.0], [0.5, 0.5]])
    e = module_energy(m, inten, ref, [1, 0], [2, 4], lam=0.1)
    assert e == pytest.approx(0.9 * (0.5 + 0.5 + 2.0) / 3 + 0.1 * ((0.5**2 + 0) / 2))
    assert module_energy(m, inten, ref, [3, 0], [2, 4]) == math.inf


def test_neighbourhood_model_values():
    model = NeighbourhoodModel(base=0.2, edge=0.1, corner=0.01, far=0.001)
    m = np.zeros((7, 7), dtype=bool)
    m[3, 3] = True
    assert model(m)[3, 3] == pytest.approx(0.2)
    assert model(m)[0, 0] == 1.0
    m[2:5, 2:5] = True
    assert model(m)[3, 3] == pytest.approx(0.2 + 4 * 0.1 + 4 * 0.01)
    m[3, 1] = True
    assert model(m)[3, 3] == pytest.approx(0.2 + 4 * 0.1 + 4 * 0.01 + 0.001)


def test_fit_recovers_a_known_model():
    truth = NeighbourhoodModel(base=0.3, edge=0.09, corner=0.02, far=0.004)
    rng = np.random.default_rng(5)
    mats = [rng.random((21, 21)) < 0.5 for _ in range(3)]
    fitted = fit_neighbourhood_model(mats, [truth(m) for m in mats])
    for name in ("base", "edge", "corner", "far"):
        assert getattr(fitted, name) == pytest.approx(getattr(truth, name), abs=1e-9)


def test_blob_stats():
    m = np.zeros((5, 5), dtype=bool)
    m[0, 0:3] = True  # blob of 3
    m[1, 3] = True  # diagonal neighbour: separate under 4-connectivity
    m[4, 4] = True
    st = blob_stats(m)
    assert (st.n_black, st.n_blobs, st.sizes, st.max_size, st.n_isolated) == (5, 3, (3, 1, 1), 3, 2)
    assert st.mean_size == pytest.approx(5 / 3)


def test_ao_plate_is_watertight_with_exact_pockets():
    sym = encode("HI", version=1, ecc="L", mask=0)
    model = AOModel(depth=1.0, module=1.2)
    mesh = model.plate(sym.matrix)
    assert mesh.is_watertight
    side = (21 + 2 * model.border) * 1.2
    full = side * side * (model.depth + model.floor)
    removed = int(sym.matrix.sum()) * 1.2 * 1.2 * model.depth
    removed += connector_volume(sym.matrix * model.depth, 1.2)  # joins at diagonal contacts
    assert mesh.volume == pytest.approx(full - removed, rel=VOLUME_RTOL)


def test_ao_model_isolated_pocket_matches_view_factor():
    """Centre of a lone square pocket's floor sees the opening: F(X), X = w / (2 t)."""
    m = np.zeros((5, 5), dtype=bool)
    m[2, 2] = True
    model = AOModel(depth=1.0, module=1.2, samples=1, n_rays=256)
    x = 1.2 / 2.0
    s = x / math.sqrt(1 + x * x)
    expected = (4 / math.pi) * s * math.atan(s)
    values = model(m)
    assert values[2, 2] == pytest.approx(expected, abs=AO_TOL)
    assert values[0, 0] == pytest.approx(1.0)


def test_proxy_result_is_darker_under_ao(proxy):
    """The real check: mean AO of black modules falls, at 1 mm depth, 1.2 mm modules."""
    sym = encode("HELLO", version=2, ecc="M")
    res = optimize(sym, proxy)
    ao = AOModel(depth=1.0, module=1.2, samples=3, n_rays=32)
    before = ao(sym.matrix)[sym.matrix].mean()
    after = ao(res.matrix)[res.matrix].mean()
    assert after < before


@pytest.mark.parametrize(
    "kwargs,match",
    [({"lam": 1.5}, "lam"), ({"reserve": -1}, "reserve"), ({"seed": -2}, "seed"),
     ({"steps": ("mask", "shuffle")}, "step"),
     ({"search": "pixel"}, "flip search")],
)
def test_bad_arguments(kwargs, match, proxy):
    sym = encode("HI", version=1)
    with pytest.raises(InputError, match=match):
        optimize(sym, proxy, **kwargs)


def test_bad_symbol_and_model(proxy):
    with pytest.raises(InputError, match="QRSymbol"):
        optimize(np.zeros((21, 21), dtype=bool), proxy)
    sym = encode("HI", version=1)
    with pytest.raises(InputError, match="callable"):
        optimize(sym, 3)
    with pytest.raises(InputError, match="shape"):
        optimize(sym, lambda m: np.ones(3))
    with pytest.raises(InputError, match="base"):
        NeighbourhoodModel(base=0.0)
    with pytest.raises(InputError, match="depth"):
        AOModel(depth=-1.0)
