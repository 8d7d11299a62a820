"""`unroll serve`: a bundle on 127.0.0.1, and nothing outside it."""

import http.client
import os
import signal
import socket
import subprocess
import sys
import threading
import urllib.request

import pytest

from editor.cli import serve
from editor import tours


@pytest.fixture(scope="module")
def bundles(tmp_path_factory, small_demo_pano):
    from editor.ops import worlds
    world = worlds.world_from_panorama(small_demo_pano, "Served", "", "test")
    root = tmp_path_factory.mktemp("serve")
    (root / "secret.txt").write_text("outside the bundle")
    folder = tours.export_world(world, root / "tour", "pannellum")
    archive = tours.export_world(world, root / "tour", "pannellum", as_zip=True)
    return root, folder, archive


def running(bundle):
    server = serve.make_server(bundle, 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


@pytest.fixture(scope="module", params=["folder", "zip"])
def server(request, bundles):
    root, folder, archive = bundles
    server = running(folder if request.param == "folder" else archive)
    yield server
    server.shutdown()
    server.server_close()


def get(server, target, method="GET", host="127.0.0.1", headers=()):
    """Status and body of a request sent exactly as written (no client-side clean-up)."""
    conn = http.client.HTTPConnection(*server.server_address, timeout=10)
    try:
        conn.putrequest(method, target, skip_host=True, skip_accept_encoding=True)
        conn.putheader("Host", host)
        for name, value in headers:
            conn.putheader(name, value)
        conn.endheaders()
        response = conn.getresponse()
        return response.status, response.read(), response
    finally:
        conn.close()


def test_serves_the_page_and_its_images(server):
    status, body, response = get(server, "/")
    assert status == 200 and b"pannellum" in body
    assert response.getheader("Content-Type") == "text/html"
    assert response.getheader("Cache-Control") == "no-cache"
    assert get(server, "/index.html")[1] == body
    status, jpeg, response = get(server, "/images/s1.jpg?v=2")
    assert status == 200 and jpeg[:2] == b"\xff\xd8"
    assert response.getheader("Content-Type") == "image/jpeg"
    assert int(response.getheader("Content-Length")) == len(jpeg)
    assert get(server, "/pannellum/pannellum.js")[2].getheader("Content-Type") == "text/javascript"
    status, body, response = get(server, "/images/s1.jpg", "HEAD")
    assert status == 200 and body == b"" and int(response.getheader("Content-Length")) > 0
    assert get(server, "/images/s1.jpg", "POST")[0] == 501
    assert server.url == f"http://127.0.0.1:{server.server_address[1]}/"
    with urllib.request.urlopen(server.url + "images/s1.jpg", timeout=10) as r:
        assert r.read() == jpeg


@pytest.mark.parametrize("target", [
    "/../secret.txt", "/%2e%2e/secret.txt", "/images/../../secret.txt", "/..%2fsecret.txt",
    "/images/%2e%2e%2f%2e%2e%2fsecret.txt", "/..\\secret.txt", "/%5c..%5csecret.txt",
    "//etc/passwd", "/etc/passwd", "/%2fetc%2fpasswd", "/%00", "/images/s1.jpg%00.txt",
    "/.unroll", "/%ff", "http://127.0.0.1/../secret.txt", "*", "/images/", "/images//s1.jpg",
    "/missing.html"])
def test_nothing_outside_and_no_listings(server, target):
    status, body, _ = get(server, target)
    assert status in (400, 404), (target, status)
    assert b"outside the bundle" not in body and b"root:" not in body


def test_symbolic_links_out_of_the_folder_are_refused(bundles, tmp_path):
    root, folder, _ = bundles
    link_out = folder / "images" / "out.txt"
    link_in = folder / "images" / "again.jpg"
    link_out.symlink_to(root / "secret.txt")
    link_in.symlink_to(folder / "images" / "s1.jpg")
    try:
        s = running(folder)
        try:
            assert get(s, "/images/out.txt")[0] == 404
            assert get(s, "/images/again.jpg")[0] == 200  # inside: fine
        finally:
            s.shutdown()
            s.server_close()
    finally:
        link_out.unlink()
        link_in.unlink()


def test_listens_on_loopback_only(bundles):
    s = running(bundles[1])
    try:
        host, port = s.server_address
        assert host == "127.0.0.1"
        # Another loopback address of this machine reaches every interface's listeners but
        # not a socket bound to 127.0.0.1.
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection(("127.0.0.2", port), timeout=5).close()
    finally:
        s.shutdown()
        s.server_close()


def test_what_cannot_be_served(tmp_path, bundles):
    with pytest.raises(serve.ServeError, match="no such folder"):
        serve.make_server(tmp_path / "nothing", 0)
    (tmp_path / "plain").mkdir()
    with pytest.raises(serve.ServeError, match="no index.html"):
        serve.make_server(tmp_path / "plain", 0)
    (tmp_path / "x.zip").write_bytes(b"not a zip")
    with pytest.raises(serve.ServeError, match="not a readable zip"):
        serve.make_server(tmp_path / "x.zip", 0)
    busy = serve.make_server(bundles[1], 0)
    try:
        with pytest.raises(serve.ServeError, match="--port"):
            serve.make_server(bundles[1], busy.server_address[1])
    finally:
        busy.server_close()


def test_cli_prints_the_address_and_stops_on_ctrl_c(bundles):
    env = dict(os.environ, PYTHONPATH=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    with subprocess.Popen([sys.executable, "-m", "editor", "serve", str(bundles[1]),
                           "--port", "0", "--no-browser"], stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True, env=env,
                          # A runner started in the background ignores SIGINT, and so would
                          # the child (Python then never raises KeyboardInterrupt).
                          preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)) as p:
        try:
            line = p.stdout.readline()
            assert "(Ctrl+C stops)" in line
            url = line.split(" at ")[1].split()[0]
            with urllib.request.urlopen(url, timeout=10) as r:
                assert r.status == 200
            p.send_signal(signal.SIGINT)
            assert p.wait(timeout=10) == 0
            assert p.stderr.read().strip() == "stopped"  # and no log line for a 200
        finally:
            if p.poll() is None:
                p.kill()
    r = subprocess.run([sys.executable, "-m", "editor", "serve", str(bundles[0] / "nope")],
                       capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 1 and r.stderr.count("\n") == 1 and "no such folder" in r.stderr


def test_only_our_own_host_name_is_answered(server):
    """A page whose name was rebound to 127.0.0.1 sends its own Host: refused."""
    port = server.server_address[1]
    for host in ("evil.example", f"evil.example:{port}", f"127.0.0.1.evil:{port}"):
        assert get(server, "/index.html", host=host)[0] == 404
    for host in (f"localhost:{port}", f"127.0.0.1:{port}", "LOCALHOST"):
        assert get(server, "/index.html", host=host)[0] == 200


def test_a_zip_bomb_member_is_not_served_and_big_members_stream(tmp_path):
    import zipfile
    archive = tmp_path / "bomb.zip"
    with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("index.html", "<html>tour</html>")
        zf.writestr("bomb.bin", b"\0" * (64 << 20))   # 64 MiB of zeros: ~1000:1
        zf.writestr("big.bin", os.urandom(3 << 20))    # 3 MiB that do not compress
    server = running(archive)
    try:
        note = server.site.note()
        assert note.startswith(f"{archive}: 1 member(s) not served: 'bomb.bin' compresses ")
        assert note.endswith(":1 (a zip bomb?)")
        assert get(server, "/bomb.bin")[0] == 404
        status, body, _ = get(server, "/big.bin")
        assert status == 200 and len(body) == 3 << 20
        with zipfile.ZipFile(archive) as zf:
            assert body == zf.read("big.bin")
    finally:
        server.shutdown()
        server.server_close()


# -- pages of other sites ---------------------------------------------------------------------
SCENE_FILES = ["/", "/index.html", "/tour.json", "/images/s1.jpg", "/images"]


def foreign_headers(port):
    """What a browser sends when a page of another origin includes a file of ours."""
    return [[("Sec-Fetch-Site", "cross-site")],
            [("Sec-Fetch-Site", "same-site")],  # another port of 127.0.0.1: another program
            [("Sec-Fetch-Site", "CROSS-SITE")],
            [("Origin", "http://evil.example")],
            [("Origin", "null")],  # a sandboxed frame, a file:// page
            [("Origin", f"http://127.0.0.1:{port + 1}")],
            [("Origin", f"https://127.0.0.1:{port}")],
            [("Referer", "http://evil.example/page.html")],
            [("Referer", f"http://127.0.0.1.evil.example:{port}/")],
            [("Referer", "not a URL at all:99999")],
            [("Sec-Fetch-Site", "same-origin"), ("Referer", "http://evil.example/")]]


def test_pages_of_other_sites_get_no_scene_data(server):
    port = server.server_address[1]
    for headers in foreign_headers(port):
        for target in SCENE_FILES:
            for method in ("GET", "HEAD"):
                status, body, response = get(server, target, method, f"127.0.0.1:{port}",
                                             headers)
                assert status == 403, (headers, target, method, status)
                assert b"Served" not in body and b"\xff\xd8" not in body
                assert response.getheader("Location") is None


def test_our_own_pages_and_direct_navigation_are_answered(server):
    port = server.server_address[1]
    for headers in [[], [("Sec-Fetch-Site", "none")], [("Sec-Fetch-Site", "same-origin")],
                    [("Origin", f"http://127.0.0.1:{port}")],
                    [("Origin", f"http://localhost:{port}")],
                    [("Sec-Fetch-Site", "same-origin"),
                     ("Referer", f"http://127.0.0.1:{port}/index.html")],
                    [("Referer", f"http://LOCALHOST:{port}/images/")]]:
        status, body, response = get(server, "/images/s1.jpg", host=f"127.0.0.1:{port}",
                                     headers=headers)
        assert status == 200 and body[:2] == b"\xff\xd8", headers
        # Browsers without Sec-Fetch-Site still keep another origin's page from using it.
        assert response.getheader("Cross-Origin-Resource-Policy") == "same-origin"
    # DNS rebinding is still refused, whatever the page claims.
    assert get(server, "/index.html", host="evil.example",
               headers=[("Sec-Fetch-Site", "same-origin")])[0] == 404


# -- load -------------------------------------------------------------------------------------
def raw_request(sock, port):
    sock.sendall(f"GET /index.html HTTP/1.0\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())


def test_idle_connections_are_dropped(bundles, monkeypatch):
    monkeypatch.setattr(serve, "IDLE_TIMEOUT", 0.5, raising=False)
    s = running(bundles[1])
    try:
        with socket.create_connection(s.server_address, timeout=10) as idle:
            assert idle.recv(100) == b""  # closed by the server, not by our 10 s
    finally:
        s.shutdown()
        s.server_close()


def test_connections_past_the_cap_wait_for_a_free_one(bundles, monkeypatch):
    monkeypatch.setattr(serve, "MAX_CONNECTIONS", 2, raising=False)
    s = running(bundles[1])
    port = s.server_address[1]
    try:
        idle = [socket.create_connection(s.server_address, timeout=10) for _ in range(2)]
        with socket.create_connection(s.server_address, timeout=0.5) as third:
            raw_request(third, port)
            with pytest.raises(TimeoutError):
                third.recv(100)  # both places are taken
            idle[0].close()
            third.settimeout(10)
            assert third.recv(100).startswith(b"HTTP/1.0 200")
        idle[1].close()
    finally:
        s.shutdown()
        s.server_close()


def test_the_cap_follows_the_descriptor_limit(monkeypatch):
    import resource
    for soft, cap in [(64, 24), (256, 120), (20, 4), (1 << 20, 256),
                      (resource.RLIM_INFINITY, 256)]:
        monkeypatch.setattr(resource, "getrlimit", lambda _, soft=soft: (soft, soft))
        assert serve.connection_cap() == cap, soft


def test_idle_connections_do_not_starve_a_small_descriptor_limit(bundles):
    """70 idle connections to a server with 64 file descriptors: a browser is still answered."""
    import resource
    import time
    code = ("import sys; from editor.cli import serve; serve.IDLE_TIMEOUT = 1; "
            "s = serve.make_server(sys.argv[1], 0); print(s.server_address[1], flush=True); "
            "s.serve_forever()")
    env = dict(os.environ, PYTHONPATH=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    limit = lambda: resource.setrlimit(resource.RLIMIT_NOFILE, (64, 64))  # noqa: E731
    with subprocess.Popen([sys.executable, "-c", code, str(bundles[1])], env=env,
                          stdout=subprocess.PIPE, text=True, preexec_fn=limit) as p:
        try:
            port = int(p.stdout.readline())
            idle = []
            for _ in range(70):
                try:
                    idle.append(socket.create_connection(("127.0.0.1", port), timeout=1))
                except OSError:
                    pass  # the listen queue is full: that is the starvation
            start = time.monotonic()
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=30) as r:
                assert r.status == 200
            assert time.monotonic() - start < 20
            for sock in idle:
                sock.close()
        finally:
            p.kill()


def test_the_request_log_sends_no_terminal_control(server, capsys):
    with socket.create_connection(server.server_address, timeout=10) as sock:
        sock.sendall(b"GET /\x1b[2J\x1b]0;owned\x07\x00x HTTP/1.0\r\n\r\n")
        assert sock.recv(100).startswith(b"HTTP/1.0 404")
    err = capsys.readouterr().err
    assert "404" in err and "\\x1b[2J" in err and err.count("\n") == 1
    assert not any(c in err for c in "\x1b\x07\x00")


# -- hostile archives -------------------------------------------------------------------------
def test_a_zip_with_too_many_entries_is_refused_at_start(tmp_path, monkeypatch):
    import zipfile
    from editor.tours import bundle
    monkeypatch.setattr(bundle, "MAX_ENTRIES", 10)
    archive = tmp_path / "many.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("index.html", "<html>tour</html>")
        for i in range(10):
            zf.writestr(f"f/{i}.txt", "")
    with pytest.raises(serve.ServeError, match=r"many\.zip: 11 entries, more than 10"):
        serve.make_server(archive, 0)


def test_the_member_list_is_read_once(bundles, monkeypatch):
    import zipfile
    reads = []
    real = zipfile.ZipFile._RealGetContents
    monkeypatch.setattr(zipfile.ZipFile, "_RealGetContents",
                        lambda zf: reads.append(1) or real(zf))
    s = running(bundles[2])
    try:
        for _ in range(3):
            assert get(s, "/images/s1.jpg")[0] == 200
        assert len(reads) == 1
    finally:
        s.shutdown()
        s.server_close()


def lying_zip(path, how, compression):
    """A zip whose member `m.bin` (5000 bytes) is damaged `how`: a bad CRC, or data longer or
    shorter than its central directory says (with a CRC that matches what zipfile yields)."""
    import struct
    import zipfile
    import zlib
    data = os.urandom(5000)
    with zipfile.ZipFile(path, "w", compression) as zf:
        zf.writestr("index.html", "<html>tour</html>")
        zf.writestr("m.bin", data)
    raw = bytearray(path.read_bytes())
    entry = next(i for i in range(len(raw)) if raw[i:i + 4] == b"PK\x01\x02"
                 and raw[i + 46:i + 51] == b"m.bin")  # its central directory entry
    size, crc = {"bad crc": (5000, zlib.crc32(data) ^ 1),
                 "longer": (4000, zlib.crc32(data[:4000])),
                 "shorter": (6000, zlib.crc32(data))}[how]
    struct.pack_into("<I", raw, entry + 16, crc)
    struct.pack_into("<I", raw, entry + 24, size)
    path.write_bytes(bytes(raw))
    return data


@pytest.mark.parametrize("how,problem", [("bad crc", "CRC"), ("longer", "more than"),
                                         ("shorter", "ends after")])
@pytest.mark.parametrize("compression", [0, 8], ids=["stored", "deflated"])
def test_a_damaged_member_is_an_error_not_a_partial_200(tmp_path, capsys, how, problem,
                                                        compression):
    data = lying_zip(tmp_path / "lies.zip", how, compression)
    s = running(tmp_path / "lies.zip")
    try:
        for method in ("GET", "HEAD", "GET"):  # and again: a damaged member stays one
            status, body, _ = get(s, "/m.bin", method)
            assert status == 500, (method, status)
            assert data[:100] not in body
        assert get(s, "/index.html")[0] == 200
    finally:
        s.shutdown()
        s.server_close()
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if "m.bin" in line]
    assert lines and all("lies.zip" in line and problem in line for line in lines), err
