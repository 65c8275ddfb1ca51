"""data=photos on folders that cannot give a cloud: one line each, and nothing left behind that blocks a rerun."""
import sys

import numpy as np
import pytest
from PIL import Image

from mvsmamba.data.io import MVSDataError
from mvsmamba.photos import folder as folder_module
from mvsmamba.photos import sfm
from mvsmamba.photos.dataset import PhotosDataset
from mvsmamba.photos.folder import list_photos
from mvsmamba.photos.sfm import SfmOptions, cache_key, cached_sfm, import_pycolmap


def _photo(path, seed=0):
    Image.fromarray(np.random.default_rng(seed).integers(0, 256, (64, 96, 3), dtype=np.uint8)).save(path)


def _one_line(error) -> str:
    assert "\n" not in str(error.value)
    return str(error.value)


def test_an_empty_folder_and_a_folder_of_other_files_say_what_data_root_must_be(tmp_path):
    with pytest.raises(MVSDataError, match="no photographs found; data.root must be a folder of photos") as e:
        PhotosDataset(tmp_path)
    _one_line(e)
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(MVSDataError, match=r"no photographs found \(1 other files\)"):
        PhotosDataset(tmp_path)
    with pytest.raises(MVSDataError, match="photo folder not found"):
        PhotosDataset(tmp_path / "nope")


def test_one_photo_is_refused_naming_it(tmp_path):
    _photo(tmp_path / "IMG_1.jpg")
    (tmp_path / "broken.png").write_bytes(b"\x89PNG nothing")
    with pytest.raises(MVSDataError, match=r"one photo \(IMG_1.jpg\); MVS needs at least 2") as e:
        PhotosDataset(tmp_path)
    _one_line(e)


def test_files_are_listed_in_the_order_a_user_reads_their_names(tmp_path):
    for name in ("IMG_10.jpg", "IMG_5.jpg", "IMG_9.JPG"):
        _photo(tmp_path / name)
    (tmp_path / ".hidden.jpg").write_bytes(b"")
    (tmp_path / ".mvsmamba").mkdir()
    assert [p.name for p in list_photos(tmp_path)] == ["IMG_5.jpg", "IMG_9.JPG", "IMG_10.jpg"]


def test_without_pycolmap_one_line_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pycolmap", None)  # what an environment without it gives
    with pytest.raises(MVSDataError, match=r'pip install -e "\.\[photos\]"') as e:
        import_pycolmap()
    _one_line(e)


def test_the_cache_is_keyed_by_the_photos_bytes_and_the_options(tmp_path):
    for i in range(2):
        _photo(tmp_path / f"{i}.jpg", seed=i)
    photos = list_photos(tmp_path)
    key = cache_key(photos, SfmOptions(), "4.2.1")
    assert cache_key(photos, SfmOptions(num_threads=1), "4.2.1") == key  # threads change the time only
    assert cache_key(photos, SfmOptions(matcher="sequential"), "4.2.1") != key
    assert cache_key(photos, SfmOptions(), "4.3.0") != key
    _photo(tmp_path / "1.jpg", seed=5)
    assert cache_key(list_photos(tmp_path), SfmOptions(), "4.2.1") != key


def test_a_read_only_photo_folder_puts_the_model_in_the_fallback_or_says_where_it_can_go(tmp_path, monkeypatch):
    writable = {tmp_path / "photos" / ".mvsmamba": False, tmp_path / "fallback": True}
    monkeypatch.setattr(sfm, "writable_folder", lambda path: writable.get(path, True))
    assert sfm.cache_folder(tmp_path / "photos", "abc", tmp_path / "fallback") == tmp_path / "fallback" / "photos_abc"
    writable[tmp_path / "fallback"] = False
    with pytest.raises(MVSDataError, match=r"not writable and neither is data.options.fallback_cache_dir=.*: set it "
                                           "to a folder you can write") as e:
        sfm.cache_folder(tmp_path / "photos", "abc", tmp_path / "fallback")
    _one_line(e)
    assert folder_module.writable_folder(tmp_path / "new")


def test_sfm_that_fails_leaves_no_model_behind(tmp_path, monkeypatch):
    pytest.importorskip("pycolmap")
    for i in range(2):
        _photo(tmp_path / f"{i}.jpg", seed=i)

    def fails(pycolmap, folder, photos, options, work):
        (work / "sparse").mkdir(parents=True)  # half-written
        raise MVSDataError("SfM registered none of the 2 photos")

    monkeypatch.setattr(sfm, "_run", fails)
    with pytest.raises(MVSDataError, match="registered none"):
        cached_sfm(tmp_path, list_photos(tmp_path), SfmOptions(), None)
    assert list((tmp_path / ".mvsmamba").iterdir()) == []


def test_unknown_sfm_options_and_matchers_are_named(tmp_path):
    for i in range(2):
        _photo(tmp_path / f"{i}.jpg", seed=i)
    with pytest.raises(MVSDataError, match=r"unknown options \['matchr'\]"):
        PhotosDataset(tmp_path, sfm={"matchr": "exhaustive"})
    with pytest.raises(MVSDataError, match="matcher must be one of auto, exhaustive, sequential, spatial"):
        SfmOptions(matcher="vocab").matcher_for(3)
    assert SfmOptions().matcher_for(40) == "exhaustive" and SfmOptions().matcher_for(41) == "sequential"


def test_a_folder_with_a_colmap_model_skips_sfm_and_a_known_distance_sets_the_unit(tmp_path, monkeypatch):
    from mvsmamba.synthetic.colmap_layout import write_colmap_model

    info = write_colmap_model(tmp_path, n_views=4, image_size=(64, 96), seed=1, points_per_view=60)
    monkeypatch.setattr(sfm, "cached_sfm", None)  # SfM must not run
    plain = PhotosDataset(tmp_path, n_views=3)
    assert [p.status for p in plain.photos] == ["registered"] * 4 and "existing_model" in plain.sfm
    a, b = info["cameras"][0].centre, info["cameras"][2].centre
    scaled = PhotosDataset(tmp_path, n_views=3, known_distance=[info["names"][0], "view_002", 3.0], unit="m")
    assert scaled.depth_unit == "m" and scaled.scale == pytest.approx(3.0 / np.linalg.norm(a - b))
    np.testing.assert_allclose(scaled[0]["depth_values"].numpy(), plain[0]["depth_values"].numpy() * scaled.scale,
                               rtol=1e-5)
    with pytest.raises(MVSDataError, match="names 'nope.jpg', which is not a registered photo"):
        PhotosDataset(tmp_path, n_views=3, known_distance=["nope.jpg", "view_002", 3.0])
