"""Typed records for what tours declare, validated before anything is built (pydantic).

Every tour is untrusted: a field of the wrong type, a non-finite number, a size past the
image limits or a position or cell far off the map is refused here with one line naming
the file, the field and the problem, so an import never half-builds a world or writes one
that would not open. Unknown fields are ignored (real tours carry many we do not use).
"""

from __future__ import annotations

from typing import Annotated, Any, TypeVar

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError

from .. import PIXEL_LIMIT
from ..world.document import MAX_CELL, MAX_TEXT
from ..world.model import DEFAULT_CAMERA_HEIGHT, MAX_POSITION
from .bundle import TourImportError
MAX_SCENES = 10_000
MAX_HOTSPOTS = 1_000


def _id_text(value: Any) -> Any:
    """Ids may be numbers in hand-written tours (Pannellum accepts them); keep them as text."""
    return str(value) if isinstance(value, int) and not isinstance(value, bool) else value


Finite = Annotated[float, Field(allow_inf_nan=False)]
Text = Annotated[str, Field(max_length=MAX_TEXT)]
Id = Annotated[str, BeforeValidator(_id_text), Field(min_length=1, max_length=128)]
Coordinate = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_POSITION, le=MAX_POSITION)]
CellIndex = Annotated[int, Field(strict=True, ge=-MAX_CELL, le=MAX_CELL)]
Size = Annotated[int, Field(strict=True, gt=0, le=16384)]


class Record(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)


# -- Pannellum -------------------------------------------------------------------------------
class PannellumHotSpot(Record):
    type: str | None = None
    sceneId: Id | None = None
    yaw: Finite = 0.0


class PannellumScene(Record):
    type: str = "equirectangular"
    panorama: Text | None = None
    basePath: Text = ""
    title: Text | None = None
    author: Text | None = None
    northOffset: Finite = 0.0
    firstScene: Id | None = None   # in "default"
    hotSpots: list[PannellumHotSpot] = Field(default_factory=list, max_length=MAX_HOTSPOTS)


class PannellumConfig(Record):
    default: PannellumScene | None = None
    firstScene: Id | None = None
    title: Text | None = None
    scenes: dict[Id, PannellumScene] | None = Field(default=None, max_length=MAX_SCENES)


# -- Unroll's web bundle ---------------------------------------------------------------------
class WebLevel(Record):
    width: Size
    file: Text


class WebDepth(Record):
    width: Size
    file: Text
    origin: Annotated[str, Field(max_length=16)] | None = None


class WebScene(Record):
    id: Id
    title: Text | None = None
    prompt: Text = ""
    position: tuple[Coordinate, Coordinate] = (0.0, 0.0)
    cell: tuple[CellIndex, CellIndex] | None = None
    levels: list[WebLevel] = Field(min_length=1, max_length=16)
    depth: WebDepth | None = None


class WebLink(Record):
    source: Id = Field(alias="from")
    target: Id = Field(alias="to")
    yaw: Finite
    distance: Annotated[float, Field(allow_inf_nan=False, ge=0, le=MAX_POSITION)]


class WebWorld(Record):
    title: Text = "Imported"
    prompt: Text = ""
    start: Id | None = None
    camera_height: Annotated[float, Field(gt=0, lt=1)] = DEFAULT_CAMERA_HEIGHT
    scenes: list[WebScene] = Field(max_length=MAX_SCENES)
    links: list[WebLink] = Field(default_factory=list)


# -- Marzipano -------------------------------------------------------------------------------
class MarzipanoLevel(Record):
    size: Size
    tileSize: Size | None = None
    fallbackOnly: bool = False


class MarzipanoLink(Record):
    yaw: Finite
    target: Id


class MarzipanoScene(Record):
    id: Id
    name: Text | None = None
    levels: list[MarzipanoLevel] = Field(default_factory=list, max_length=16)
    equirect: Text | None = None
    linkHotspots: list[MarzipanoLink] = Field(default_factory=list, max_length=MAX_HOTSPOTS)


class MarzipanoData(Record):
    name: Text | None = None
    scenes: list[MarzipanoScene] = Field(min_length=1, max_length=MAX_SCENES)


R = TypeVar("R", bound=Record)


def parse(record: type[R], data: Any, what: str) -> R:
    """`data` as a `record`, or TourImportError naming the first bad field."""
    try:
        return record.model_validate(data)
    except ValidationError as exc:
        error = exc.errors()[0]
        where = ".".join(str(p) for p in error["loc"]) or "the data"
        raise TourImportError(f"{what}: {where}: {error['msg']}") from None


def face_fits(size: int) -> bool:
    """Whether the panorama rebuilt from cube faces of `size` (4·size wide) fits the limit."""
    return (4 * size) * (2 * size) <= PIXEL_LIMIT
