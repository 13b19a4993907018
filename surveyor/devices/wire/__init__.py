"""Rangefinder wire protocols, one module per family, and the registry of their ``protocol=`` names.

``jrt`` (Chengdu JRT 0xAA), ``addr80`` (0x80 address modules), ``letter`` (single-letter ASCII),
``egismos`` (Egismos v2), ``glm`` (Bosch GLM / PLR MT protocol), ``disto`` (legacy Leica DISTO
GSI). :mod:`.base` has the events and the resync loop they share.
"""

from __future__ import annotations

from surveyor.devices.wire.addr80 import Addr80Protocol, addr80_frame
from surveyor.devices.wire.base import Ack, DeviceFault, Event, Measurement, RangefinderProtocol
from surveyor.devices.wire.disto import DistoProtocol
from surveyor.devices.wire.egismos import EgismosProtocol, egismos_frame
from surveyor.devices.wire.glm import GlmProtocol, crc8_glm, glm_frame
from surveyor.devices.wire.jrt import JrtProtocol, jrt_frame
from surveyor.devices.wire.letter import LetterProtocol

PROTOCOLS: dict[str, type[RangefinderProtocol]] = {
    cls.name: cls
    for cls in (JrtProtocol, Addr80Protocol, LetterProtocol, EgismosProtocol, GlmProtocol, DistoProtocol)
}
"""Protocol classes by the ``protocol=`` name used in ``serial:`` and ``ble:`` URLs."""

__all__ = [
    "PROTOCOLS",
    "Ack",
    "Addr80Protocol",
    "DeviceFault",
    "DistoProtocol",
    "EgismosProtocol",
    "Event",
    "GlmProtocol",
    "JrtProtocol",
    "LetterProtocol",
    "Measurement",
    "RangefinderProtocol",
    "addr80_frame",
    "crc8_glm",
    "egismos_frame",
    "glm_frame",
    "jrt_frame",
]
