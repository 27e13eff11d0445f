"""Settings expansion, seeded sampling, chunking and chunk hashes."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from _sweep_util import SMALL, spec_of
from engagerl.sweep import Plan
from engagerl.sweep.plan import RANDOM_BLOCK, subtract_intervals
from engagerl.sweep.spec import with_overrides

PLAN = Plan(spec_of(SMALL))


def test_grid_list_random_order():
    spec = spec_of('[sweep]\nmodel = "meta"\n[grid]\ngamma = [0.1, 0.2]\nalpha_a = [1, 2, 3]\n'
                   "[list]\nmu = [0.5, 0.6]\ntau1 = [5, 6]\n"
                   "[random]\nsamples = 2\ntau2 = [1, 10]\n")
    plan = Plan(spec)
    v = plan.values(0, plan.n_settings)
    assert v.shape == (2 * 3 * 2 * 2, 5)
    expect = [(g, a, m, t) for g, a in itertools.product((0.1, 0.2), (1, 2, 3))
              for m, t in ((0.5, 5), (0.6, 6)) for _ in range(2)]
    np.testing.assert_array_equal(v[:, :4], np.array(expect))
    assert np.all((v[:, 4] > 1) & (v[:, 4] <= 10))
    assert len(np.unique(v[:, 4])) == v.shape[0]  # a fresh sample for every setting


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(0, PLAN.n_settings), min_size=0, max_size=6))
def test_values_do_not_depend_on_how_the_settings_are_split(cuts):
    edges = sorted({0, PLAN.n_settings, *cuts})
    parts = [PLAN.values(a, b) for a, b in itertools.pairwise(edges)]
    np.testing.assert_array_equal(np.concatenate(parts), PLAN.values(0, PLAN.n_settings))


def test_sampling_is_seeded_and_crosses_blocks_consistently():
    text = ('[sweep]\nmodel = "meta"\nseed = 3\n[random]\nsamples = 200000\n'
            "mu = [0, 1]\ntau1 = {low = 1, high = 1000, log = true}\n")
    plan = Plan(spec_of(text))
    a, b = RANDOM_BLOCK - 5, RANDOM_BLOCK + 5
    np.testing.assert_array_equal(plan.values(a, b),
                                  np.concatenate([plan.values(a, RANDOM_BLOCK),
                                                  plan.values(RANDOM_BLOCK, b)]))
    same = Plan(spec_of(text))
    np.testing.assert_array_equal(same.values(0, 1000), plan.values(0, 1000))
    other = Plan(spec_of(text.replace("seed = 3", "seed = 4")))
    assert not np.array_equal(other.values(0, 1000), plan.values(0, 1000))
    # fewer samples: the same first settings (a smaller search is a prefix of a bigger one)
    small = Plan(with_overrides(plan.spec, samples=1000))
    np.testing.assert_array_equal(small.values(0, 1000), plan.values(0, 1000))
    # (low, high], and log-uniform: log(tau1) is uniform
    v = plan.values(0, plan.n_settings)
    assert v[:, 0].min() > 0 and v[:, 0].max() <= 1
    assert v[:, 1].min() >= 1 and v[:, 1].max() <= 1000
    logs = np.log10(v[:, 1])
    counts = np.histogram(logs, bins=3, range=(0, 3))[0] / len(logs)
    np.testing.assert_allclose(counts, 1 / 3, atol=0.01)
    np.testing.assert_allclose(np.mean(v[:, 0]), 0.5, atol=0.005)


def test_run_ids_and_params_of_a_unit():
    u = PLAN.unit(5, 8)
    np.testing.assert_array_equal(u.run_ids(), np.arange(15, 24, dtype=np.uint64))
    p = u.run_params()
    assert p["gain"] == 80.0 and "gamma" in p
    np.testing.assert_array_equal(p["tau1"], np.repeat(PLAN.values(5, 8)[:, 2], 3))
    assert u.agent_steps == 3 * 3 * 60


def test_digest_depends_on_range_and_values():
    d = PLAN.digest(0, 4)
    assert d == PLAN.unit(0, 4).digest and len(d) == 16
    assert PLAN.digest(0, 5) != d and PLAN.digest(1, 5) != PLAN.digest(0, 4)
    other = Plan(spec_of(SMALL.replace("seed = 11", "seed = 12")))
    assert other.digest(0, 4) != d


def test_default_chunk_size_targets_ten_million_steps():
    spec = spec_of('[sweep]\nmodel = "meta"\n[random]\nsamples = 1000000\nmu = [0, 1]\n')
    assert Plan(spec).default_chunk_size() == 2000
    assert Plan(with_overrides(spec, runs=100)).default_chunk_size() == 20
    assert PLAN.default_chunk_size() == 2  # 24 settings: at least 16 chunks where possible
    assert Plan(with_overrides(spec, samples=20, runs=100)).default_chunk_size() == 2


@st.composite
def _cover(draw):
    n = draw(st.integers(1, 60))
    cuts = sorted(set(draw(st.lists(st.integers(0, n), max_size=12))) | {0, n})
    pieces = list(itertools.pairwise(cuts))
    covered = [p for p in pieces if draw(st.booleans())]
    return n, covered


@settings(max_examples=200, deadline=None)
@given(_cover(), st.integers(1, 25))
def test_pending_covers_exactly_the_uncovered_settings(cover, size):
    n, covered = cover
    text = f'[sweep]\nmodel = "meta"\n[random]\nsamples = {n}\nmu = [0, 1]\n'
    plan = Plan(spec_of(text))
    pending = list(plan.pending(covered, size))
    assert pending == subtract_intervals(list(plan.chunks(size)), covered)
    assert plan.pending_counts(covered, size) == (len(pending), sum(b - a for a, b in pending))
    done = np.zeros(n, dtype=int)
    for a, b in covered:
        done[a:b] += 1
    for a, b in pending:
        assert a < b
        assert a // size == (b - 1) // size  # never spans two nominal chunks
        done[a:b] += 1
    assert np.all(done == 1)  # every setting exactly once: nothing lost, nothing twice
    if not covered:
        assert pending == list(plan.chunks(size))


def test_subtract_intervals_examples():
    assert subtract_intervals([(0, 10)], [(2, 4), (6, 7)]) == [(0, 2), (4, 6), (7, 10)]
    assert subtract_intervals([(0, 5), (5, 10)], [(3, 7)]) == [(0, 3), (7, 10)]
    assert subtract_intervals([(0, 5)], [(0, 5)]) == []
