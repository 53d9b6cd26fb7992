"""The tiny preset on the default synthetic dataset, end to end as the README's chain runs it, on a
shortened stage-2 schedule (benchmarks/chain.py runs the full one): the bundled teachers are cache
hits, and the student, recorded as a trial records it, is close to its one-step teacher on the
test windows, as diverse, and far better than holding the last observed pose."""

import pytest

from benchmarks.chain import SHORT_BOUNDS, SHORT_EPOCHS, run_chain
from tests.conftest import finite_terms

pytestmark = pytest.mark.slow  # trains the tiny preset's student for a minute or two


def test_tiny_chain_on_the_default_dataset(tmp_path):
    chain = run_chain(tmp_path, epochs=SHORT_EPOCHS)
    assert finite_terms(chain.terms) and chain.terms.epochs_run == SHORT_EPOCHS
    # Acc_t of the study's spread validation set: the entry's K, seed and windows, computed again here
    assert chain.terms.teacher_ade_b == pytest.approx(chain.acc_teacher, rel=1e-5)
    assert not chain.misses(SHORT_BOUNDS), chain.misses(SHORT_BOUNDS)
