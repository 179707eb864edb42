"""Image descriptors beside the random CNN: HOG (scikit-image) and a GIST-like Gabor descriptor,
as `--features hog|gist` through eval.metrics.Featurizer (docs/features.md)."""

import numpy as np
import pytest

from topomem.eval.metrics import FEATURE_CHOICES, Featurizer
from topomem.io.features import IMAGE_DESCRIPTORS, image_descriptor
from topomem.io.features.gist import GistFeatures, gabor_bank
from topomem.model.frame import Frame
from topomem.sim import Camera, build_office, tour

pytest.importorskip("skimage")

NAMES = ["cnn", "hog", "gist"]


@pytest.fixture(scope="module")
def office_images():
    """Hard-camera images along the office tour: (images, positions)."""
    w = build_office()
    t, poses = tour(w)
    cam = Camera(mode="hard")
    idx = np.arange(0, len(poses), 7)[:120]
    rng = np.random.default_rng(0)
    ims = np.stack([cam.render(w, poses[i], rng=rng, time_s=float(t[i])) for i in idx])
    return ims, poses[idx, :2]


@pytest.mark.parametrize("name", NAMES)
def test_unit_norm_seeded_and_batch_equals_single(name, office_images):
    ims, _ = office_images
    d = image_descriptor(name, dim=64, seed=3)
    f = d(ims[:5])
    assert f.shape == (5, 64)
    assert np.allclose(np.linalg.norm(f, axis=1), 1.0)
    assert np.allclose(d(ims[2]), f[2], atol=1e-6)
    assert np.allclose(image_descriptor(name, dim=64, seed=3)(ims[:5]), f, atol=1e-6)
    assert not np.allclose(image_descriptor(name, dim=64, seed=4)(ims[:5]), f, atol=1e-3)


@pytest.mark.parametrize("name", NAMES)
def test_bad_shapes_are_refused(name):
    d = image_descriptor(name, dim=16)
    with pytest.raises(ValueError, match="48 x 64 x 3"):
        d(np.zeros((40, 64, 3), np.uint8))
    with pytest.raises(ValueError, match="dim"):
        IMAGE_DESCRIPTORS[name](dim=0)
    with pytest.raises(ValueError, match="unknown image descriptor"):
        image_descriptor("sift")


@pytest.mark.parametrize("name", NAMES)
def test_exposure_moves_features_less_than_a_place(name, office_images):
    """A brighter exposure of the same view stays nearer to it than views of other places do:
    the descriptors normalise the image (the hard camera drifts its exposure within a run)."""
    ims, pos = office_images
    d = image_descriptor(name)
    f = d(ims)
    bright = d(np.clip(ims.astype(float) * 1.3 + 5, 0, 255).astype(np.uint8))
    same = np.sum(f * bright, axis=1)
    far = np.linalg.norm(pos[:, None] - pos[None], axis=-1) > 3.0
    other = np.where(far, f @ f.T, -np.inf).max(axis=1)
    assert np.mean(same > other) > 0.8


@pytest.mark.parametrize("name", NAMES)
def test_near_views_look_more_alike_than_far_ones(name, office_images):
    """Appearance carries place: the mean similarity of frames within 0.5 m beats that of frames
    more than 3 m apart (a descriptor of noise, or one constant vector, would not)."""
    ims, pos = office_images
    f = image_descriptor(name)(ims)
    s = f @ f.T
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    near = (d < 0.5) & ~np.eye(len(d), dtype=bool)
    assert near.sum() > 10
    assert s[near].mean() > s[d > 3.0].mean() + 0.05


def test_gabor_bank_is_one_lobed_and_blind_to_the_mean():
    bank = gabor_bank((48, 64), scales=2, orientations=4)
    assert bank.shape == (8, 48, 64)
    assert np.all(bank[:, 0, 0] == 0)  # no response to the image's mean
    # one lobe in frequency (a complex, quadrature filter): little weight at -f where +f peaks
    for b in bank:
        i = np.unravel_index(np.argmax(b), b.shape)
        j = tuple((-np.array(i)) % np.array(b.shape))
        assert b[j] < 0.05 * b[i]
    g = GistFeatures(dim=8)
    assert g.raw_dim == 4 * 8 * 16


def test_featurizer_takes_the_descriptor_named(office_images):
    ims, _ = office_images
    frames = [Frame(0, 0.0, np.zeros(3), np.zeros(3), image=im, laser=np.full(180, 2.0)) for im in ims[:4]]
    assert {"hog", "gist"} <= set(FEATURE_CHOICES)
    for name in ("hog", "gist"):
        f = Featurizer(name, seed=0).batch(frames)
        assert np.allclose(f, image_descriptor(name, seed=0)(ims[:4]))
    cnn = Featurizer("camera", seed=0).batch(frames)
    assert np.allclose(cnn, image_descriptor("cnn", seed=0)(ims[:4]))
    assert not np.allclose(Featurizer("hog").batch(frames), cnn, atol=1e-2)
    no_image = [Frame(0, 0.0, np.zeros(3), np.zeros(3), laser=np.full(180, 2.0)) for _ in range(2)]
    with pytest.raises(ValueError, match="no camera images"):
        Featurizer("hog").batch(no_image)
    with pytest.raises(ValueError, match="features must be one of"):
        Featurizer("sift")
