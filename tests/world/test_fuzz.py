"""Property tests of every loader: arbitrary bytes give only the documented errors."""

import io
import zipfile

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from editor.world import document, images
from editor import tours

SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


@SETTINGS
@given(data=st.binary(max_size=4096))
def test_world_files(tmp_path, data):
    path = tmp_path / "fuzz.world"
    path.write_bytes(b"SQLite format 3\x00" + data if data[:1] == b"\x00" else data)
    try:
        world, doc = document.open_world(path)
        doc.close()
    except document.WorldFileError:
        pass


@SETTINGS
@given(data=st.binary(max_size=4096), suffix=st.sampled_from([".png", ".jpg", ".bmp", ".tif"]))
def test_images(tmp_path, data, suffix):
    path = tmp_path / f"fuzz{suffix}"
    path.write_bytes(data)
    try:
        images.load_panorama(path)
    except images.ImageLoadError:
        pass


@SETTINGS
@given(text=st.text(max_size=2000), kind=st.sampled_from([".json", ".html", ".js"]))
def test_tour_descriptions(tmp_path, text, kind):
    path = tmp_path / f"tour{kind}"
    path.write_text(text)
    try:
        tours.import_tour(path)
    except tours.TourImportError:
        pass


@SETTINGS
@given(names=st.lists(st.text(min_size=1, max_size=20), min_size=1, max_size=5, unique=True),
       payload=st.binary(max_size=200))
def test_zips(tmp_path, names, payload):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for n in names:
            try:
                z.writestr(n, payload)
            except (ValueError, UnicodeEncodeError, IndexError):
                pass
    path = tmp_path / "fuzz.zip"
    path.write_bytes(buf.getvalue())
    try:
        tours.import_tour(path)
    except tours.TourImportError:
        pass
