"""`unroll serve BUNDLE`: a tour bundle (a folder or a .zip) on a small local web server,
for the tours whose pages cannot load their images from file:// (Pannellum, Marzipano)
(pure Python, no Qt).

The server listens on 127.0.0.1 only and serves only what lies inside the bundle: a
request path is split into names, and one that is empty, `.`, `..`, hidden (a leading
dot), or holds a backslash or NUL is refused; a folder's path is resolved with symbolic
links followed and must stay inside the folder; a zip is read member by member, never
extracted. Folders answer with their index.html, never with a listing. Every refusal is
a plain 404, which tells nothing about what exists outside.
"""

from __future__ import annotations

import io
import mimetypes
import shutil
import stat
import sys
import urllib.parse
import zipfile
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, Union

from .tours.bundle import member_limit_problem

HOST = "127.0.0.1"
DEFAULT_PORT = 8000
TYPES = {".js": "text/javascript", ".mjs": "text/javascript", ".json": "application/json",
         ".glb": "model/gltf-binary", ".webp": "image/webp"}


class ServeError(Exception):
    """A bundle that cannot be served, or a port that cannot be had: one line."""


def request_names(target: str) -> list[str] | None:
    """The names inside the bundle a request target asks for ([] for the top), or None
    when it names nothing that can be inside (see the module's rules)."""
    path = urllib.parse.urlsplit(target).path
    if not path.startswith("/"):
        return None
    try:
        path = urllib.parse.unquote(path, errors="strict")
    except UnicodeDecodeError:
        return None
    names = path.split("/")[1:]
    if names and names[-1] == "":
        names.pop()  # "/images/" names the folder "images"
    if any(n in ("", ".", "..") or n.startswith(".") or "\\" in n or "\x00" in n
           for n in names):
        return None
    return names


# What a site finds: ("file", key) or ("folder", key); the key is a Path in a folder and
# a member name in a zip, and only the site that made it reads it.
Found = tuple[str, Any]


class FolderSite:
    """A bundle folder: files found by their resolved path, which must stay inside."""

    def __init__(self, root: Path):
        self.root = root.resolve()

    def find(self, names: list[str]) -> Found | None:
        try:
            path = self.root.joinpath(*names).resolve(strict=True)
        except (OSError, RuntimeError, ValueError):  # missing, a loop of links, NUL
            return None
        if path != self.root and self.root not in path.parents:
            return None  # a symbolic link out of the bundle
        if path.is_dir():
            return ("folder", path)
        return ("file", path) if path.is_file() else None

    def index(self, folder: Path) -> Path | None:
        found = self.find([*folder.relative_to(self.root).parts, "index.html"])
        return found[1] if found and found[0] == "file" else None

    def open(self, path: Path):
        return open(path, "rb"), path.stat().st_size


class ZipSite:
    """A zipped bundle, read in place: only its own members, by their exact names (the
    top folder's when everything lies in one)."""

    def __init__(self, archive: Path):
        self.archive = archive
        try:
            with zipfile.ZipFile(archive) as zf:
                infos = zf.infolist()
        except (OSError, zipfile.BadZipFile) as exc:
            raise ServeError(f"{archive}: not a readable zip archive ({exc})") from None
        self.members = {i.filename.rstrip("/"): i for i in infos
                        if not stat.S_ISLNK(i.external_attr >> 16) and not i.flag_bits & 0x1}
        tops = {name.split("/", 1)[0] for name in self.members}
        self.prefix = ""
        if "index.html" not in self.members and len(tops) == 1:
            self.prefix = f"{tops.pop()}/"
        self.folders = {name.rsplit("/", 1)[0] for name in self.members if "/" in name}

    def find(self, names: list[str]) -> Found | None:
        name = self.prefix + "/".join(names)
        info = self.members.get(name)
        if info is not None and not info.is_dir():
            return ("file", name)
        if not names or name in self.folders or (info is not None and info.is_dir()):
            return ("folder", name.rstrip("/"))
        return None

    def index(self, folder: str) -> str | None:
        name = f"{folder}/index.html" if folder else "index.html"
        info = self.members.get(name)
        return name if info is not None and not info.is_dir() else None

    def open(self, name: str):
        """A stream of the member (a handle per request, so threads never share one),
        within the import's limits: no member so large or so compressed that serving it
        is a zip bomb; zipfile stops at the declared size and checks the CRC."""
        info = self.members[name]
        if member_limit_problem(info):
            raise OSError(f"{name}: over the size or compression limits")
        zf = zipfile.ZipFile(self.archive)
        try:
            return _ClosingStream(zf.open(info), zf), info.file_size
        except BaseException:
            zf.close()
            raise


class _ClosingStream(io.RawIOBase):
    """A zip member's stream that closes its archive with it."""

    def __init__(self, member, archive: zipfile.ZipFile):
        super().__init__()
        self.member, self.archive = member, archive

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        data = self.member.read(len(buffer))
        buffer[:len(data)] = data
        return len(data)

    def close(self) -> None:
        if not self.closed:
            self.member.close()
            self.archive.close()
        super().close()


Site = Union[FolderSite, ZipSite]


def site_for(bundle: Path) -> Site:
    """The bundle to serve: a folder or a .zip with an index.html at its top."""
    if bundle.is_dir():
        site: Site = FolderSite(bundle)
    elif bundle.is_file() and bundle.suffix.lower() == ".zip":
        site = ZipSite(bundle)
    elif not bundle.exists():
        raise ServeError(f"{bundle}: no such folder or file")
    else:
        raise ServeError(f"{bundle}: not a bundle (a folder, or a .zip)")
    top = site.find([])
    if top is None or site.index(top[1]) is None:
        raise ServeError(f"{bundle}: no index.html at its top; not a tour bundle")
    return site


class BundleHandler(BaseHTTPRequestHandler):
    server: "BundleServer"
    server_version = "Unroll"

    def do_GET(self) -> None:
        self.answer(body=True)

    def do_HEAD(self) -> None:
        self.answer(body=False)

    def answer(self, body: bool) -> None:
        site = self.server.site
        if not self.host_is_ours():
            self.send_error(HTTPStatus.NOT_FOUND)
            return
        names = request_names(self.path)
        found = site.find(names) if names is not None else None
        if found is not None and found[0] == "folder":
            if not urllib.parse.urlsplit(self.path).path.endswith("/"):
                # Relative links in the folder's page need its URL to end in "/".
                self.send_response(HTTPStatus.MOVED_PERMANENTLY)
                self.send_header("Location", urllib.parse.urlsplit(self.path).path + "/")
                self.send_header("Content-Length", "0")
                self.end_headers()
                return
            index = site.index(found[1])
            found = ("file", index) if index is not None else None
        if found is None:
            self.send_error(HTTPStatus.NOT_FOUND)
            return
        try:
            stream, size = site.open(found[1])
        except (OSError, zipfile.BadZipFile, RuntimeError, NotImplementedError):
            self.send_error(HTTPStatus.NOT_FOUND)
            return
        self.send(stream, size, str(found[1]), body)

    def host_is_ours(self) -> bool:
        """The Host a browser sent names this server (127.0.0.1 or localhost, our port):
        a page elsewhere that rebinds its own name to 127.0.0.1 cannot read the bundle."""
        host = self.headers.get("Host")
        if host is None:
            return True  # HTTP/1.0 without one: not a browser
        port = self.server.server_address[1]
        return host.lower() in {"127.0.0.1", "localhost", f"127.0.0.1:{port}",
                                f"localhost:{port}"}

    def send(self, stream, size: int, name: str, body: bool) -> None:
        try:
            self.send_response(HTTPStatus.OK)
            suffix = Path(name).suffix.lower()
            kind = TYPES.get(suffix) or mimetypes.guess_type(name)[0] or \
                "application/octet-stream"
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(size))
            self.send_header("Cache-Control", "no-cache")  # a re-export shows at once
            self.send_header("X-Content-Type-Options", "nosniff")
            self.end_headers()
            if body:
                shutil.copyfileobj(stream, self.wfile, 1 << 20)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the browser went away mid-file
        finally:
            stream.close()

    def log_error(self, format, *args) -> None:
        pass  # the request's own line says it (log_request)

    def log_request(self, code="-", size="-") -> None:
        if isinstance(code, int) and code >= 400:  # quiet while all is well
            super().log_request(code, size)

    def log_message(self, format, *args) -> None:
        sys.stderr.write(f"{self.address_string()} {format % args}\n")


class BundleServer(ThreadingHTTPServer):
    daemon_threads = True  # Ctrl+C does not wait for a browser's open connections

    def __init__(self, site: Site, port: int):
        self.site = site
        super().__init__((HOST, port), BundleHandler)

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.server_address[1]}/"


def make_server(bundle, port: int | None = None) -> BundleServer:
    """A server of `bundle` on 127.0.0.1:`port` (None: DEFAULT_PORT, or any free port when
    that one is taken; 0: any free port), listening but not yet serving."""
    site = site_for(Path(bundle))
    problem: OSError | None = None
    for candidate in ([DEFAULT_PORT, 0] if port is None else [port]):
        try:
            return BundleServer(site, candidate)
        except OSError as exc:
            problem = exc
    assert problem is not None
    raise ServeError(f"cannot listen on {HOST} port {DEFAULT_PORT if port is None else port} "
                     f"({problem.strerror or problem}); "
                     "choose another with --port (0: any free port)")
