import numpy as np
import pytest

from cospeech import skeleton


def smooth_dirvec(T=120, seed=0, scale=0.3):
    """A smooth random unit-dirvec motion near the TED mean pose, (T, 126) float32."""
    rng = np.random.default_rng(seed)
    from scipy.ndimage import gaussian_filter1d
    noise = gaussian_filter1d(rng.normal(0, 1, (T + 40, 126)), 4.0, axis=0)[20:20 + T]
    noise = noise / noise.std() * scale
    return skeleton.normalize_vectors(skeleton.MEAN_DIR_VEC[None] + noise).astype(np.float32)


def smooth_motion(t: int = 20, seed: int = 0, amp: float = 0.15) -> np.ndarray:
    """MEAN_DIR_VEC perturbed by Gaussian-smoothed noise, renormalised: (t, 126) float32."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=(t + 40, skeleton.DIM))
    k = np.exp(-0.5 * (np.arange(-20, 21) / 6.0) ** 2)
    k /= k.sum()
    sm = np.stack([np.convolve(noise[:, j], k, mode="valid") for j in range(skeleton.DIM)], 1)[:t]
    sm *= amp / sm.std()
    return skeleton.normalize_vectors(skeleton.MEAN_DIR_VEC[None] + sm).astype(np.float32)


@pytest.fixture
def motion():
    return smooth_dirvec()


def sigint_default():
    """``preexec_fn`` for subprocesses that are stopped with SIGINT in a test.

    A shell without job control starts background jobs with SIGINT ignored,
    and Python keeps an ignored SIGINT ignored; restoring the default lets the
    child's Python install its KeyboardInterrupt handler as in a terminal.
    """
    import signal
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture(scope="module")
def one_thread():
    """One intra-op torch thread for a module's tests.

    Tiny models gain nothing from a second thread (on a busy 2-core machine it
    stalls them), and bit-exact comparisons across processes need the same
    thread count on both sides.
    """
    import torch
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def splits_read(monkeypatch):
    """The ``split`` filters of every :meth:`Corpus.select` call made while the test runs, flattened
    (``None`` for "every split")."""
    from cospeech.data.corpus import Corpus

    asked: list = []
    real_select = Corpus.select

    def spy(self, split=None, domain=None, speaker=None):
        asked.extend((split,) if split is None or isinstance(split, str) else split)
        return real_select(self, split, domain, speaker)

    monkeypatch.setattr(Corpus, "select", spy)
    return asked
