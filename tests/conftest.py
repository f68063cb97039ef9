import gc
import warnings

import pytest
import torch as th

# Two cores on CI: one torch thread keeps tests predictable and leaves the other core to the env.
th.set_num_threads(1)

# Small but real settings: update often on small batches so a short run shows learning.
FAST_KWARGS = {"learning_starts": 500, "batch_size": 64, "train_freq": 10, "buffer_size": 20_000}


@pytest.fixture
def fast_kwargs():
    return dict(FAST_KWARGS)


@pytest.fixture
def no_leaked_files():
    """Fail the test if it leaves a file open (a ResourceWarning when the handle is collected)."""
    gc.collect()  # what earlier tests left behind is collected now, outside the record: each test answers for its own
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResourceWarning)
        yield
        gc.collect()
    assert [str(w.message) for w in caught if issubclass(w.category, ResourceWarning)] == []
