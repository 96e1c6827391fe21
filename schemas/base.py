"""Building blocks of every message: the strict base model, the header and the validated types.

Plausibility starts here: no float on the bus is NaN, infinite or larger in magnitude than
:data:`MAX_MAGNITUDE` in its unit, and no position lies outside :data:`WORKSPACE_RADIUS_M`.
What needs the clock (a stamp's age, a publisher's order) is checked by the bus runtime
(``services/bus_admission.py``), which knows when a message arrived and from whom.
"""

from __future__ import annotations

import math
import time
from typing import Annotated, ClassVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field


class Message(BaseModel):
    """Base of every bus message: unknown fields are errors, bytes travel as base64 in JSON."""

    model_config = ConfigDict(
        extra="forbid",
        ser_json_bytes="base64",
        val_json_bytes="base64",
        ser_json_inf_nan="constants",
        allow_inf_nan=True,  # accepted by the parser so our own validators can name the field
    )
    #: Name used for the schema in MCAP files and by external tools.
    schema_name: ClassVar[str] = ""

    def __init_subclass__(cls, **kwargs: object) -> None:
        super().__init_subclass__(**kwargs)
        cls.schema_name = f"tmsbot.{cls.__name__}"

    def to_json(self) -> bytes:
        """Encode as UTF-8 JSON bytes (bulk fields base64)."""
        return self.__pydantic_serializer__.to_json(self)

    @classmethod
    def from_json(cls, data: bytes | str):
        """Decode and validate JSON bytes; raises pydantic.ValidationError on bad input."""
        return cls.model_validate_json(data)

    def stamp_exempt(self) -> bool:
        """True when this message is accepted whatever its header's stamp and order say (an
        e-stop engage: a stop request is never refused). The bus runtime asks."""
        return False


#: No figure on the bus is larger than this in its own unit (m, rad, px, mm, s): 1e308 is
#: finite, but it is not a measurement.
MAX_MAGNITUDE = 1e9
#: Every position on the bus (robot base, camera, head, coil frames) lies within this distance
#: of its frame's origin (m): a rig fits in a room. 1e308 m is refused, not sent to the arm.
WORKSPACE_RADIUS_M = 5.0
#: Largest integer a header holds (int64, as MCAP readers expect); the bus refuses future stamps.
MAX_INT64 = 2**63 - 1


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError(f"must be finite, got {value}")
    if abs(value) > MAX_MAGNITUDE:
        raise ValueError(f"must be within +-{MAX_MAGNITUDE:g}, got {value:g}")
    return value


def _finite_vector(value: tuple[float, ...]) -> tuple[float, ...]:
    for i, x in enumerate(value):
        if not math.isfinite(x):
            raise ValueError(f"element {i} must be finite, got {x}")
        if abs(x) > MAX_MAGNITUDE:
            raise ValueError(f"element {i} must be within +-{MAX_MAGNITUDE:g}, got {x:g}")
    return value


def _in_workspace(value: tuple[float, float, float]) -> tuple[float, float, float]:
    radius = math.sqrt(sum(x * x for x in value))
    if radius > WORKSPACE_RADIUS_M:
        raise ValueError(
            f"position must lie within {WORKSPACE_RADIUS_M} m of the frame's origin, "
            f"got {radius:.4g} m"
        )
    return value


Finite = Annotated[float, AfterValidator(_finite)]
Vector3 = Annotated[tuple[float, float, float], AfterValidator(_finite_vector)]
#: A position in metres inside the declared workspace (:data:`WORKSPACE_RADIUS_M`).
PositionM = Annotated[
    tuple[float, float, float], AfterValidator(_finite_vector), AfterValidator(_in_workspace)
]
Vector6 = Annotated[tuple[float, float, float, float, float, float], AfterValidator(_finite_vector)]
NonNegativeFinite = Annotated[float, AfterValidator(_finite), Field(ge=0.0)]


def now_ns() -> int:
    """Wall-clock time in nanoseconds: the clock every stamp uses, so processes compare."""
    return time.time_ns()


class Header(Message):
    """Common header.

    stamp_ns
        When the data was measured (ns since the Unix epoch); for derived data (a head pose,
        a coil goal, a joint command) the stamp of the measurement it was computed from.
    seq
        Per-publisher sequence number, starting at 0; gaps mean lost messages.
    frame_id
        The frame the data is expressed in (``cam``, ``base``, ``head``...).
    source_stamp_ns
        Stamp of the depth frame this message derives from (equal to ``stamp_ns`` for raw data);
        0 when no depth frame is involved (robot state, health).
    sent_ns
        Filled by the bus runtime at publication: with ``source_stamp_ns`` it gives the latency of
        every hop without relying on receive times.
    """

    stamp_ns: int = Field(ge=0, le=MAX_INT64)
    seq: int = Field(ge=0, le=MAX_INT64)
    frame_id: str = Field(min_length=1, max_length=64)
    source_stamp_ns: int = Field(default=0, ge=0, le=MAX_INT64)
    sent_ns: int = Field(default=0, ge=0, le=MAX_INT64)
