"""Building blocks of every message: the strict base model, the header and the validated types."""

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


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError(f"must be finite, got {value}")
    return value


def _finite_vector(value: tuple[float, ...]) -> tuple[float, ...]:
    for i, x in enumerate(value):
        if not math.isfinite(x):
            raise ValueError(f"element {i} must be finite, got {x}")
    return value


Finite = Annotated[float, AfterValidator(_finite)]
Vector3 = Annotated[tuple[float, float, float], AfterValidator(_finite_vector)]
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

    stamp_ns: int = Field(ge=0)
    seq: int = Field(ge=0)
    frame_id: str = Field(min_length=1, max_length=64)
    source_stamp_ns: int = Field(default=0, ge=0)
    sent_ns: int = Field(default=0, ge=0)
