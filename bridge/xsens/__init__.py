"""Xsens MTi driver: XBus codec, MTData2 / legacy MTData decoding and encoding, samples, the device session.

- ``codec``: ``Frame``, ``encode``, ``FrameParser`` (incremental, resynchronising).
- ``mtdata2`` / ``legacy``: packets to ``{name: value}`` and back.
- ``messages``: message ids, error codes and their meaning, baud codes.
- ``samples``: ``ImuSample`` and ``SampleBuilder`` (time, gaps, mounting into the body frame).
- ``session``: ``MtiSession``, the device over pyserial (imported on first use: it needs pyserial).
"""
from __future__ import annotations

from .codec import Frame, FrameParser, checksum, encode

__all__ = ["Frame", "FrameParser", "checksum", "encode", "ImuSample", "SampleBuilder", "MtiSession"]


def __getattr__(name: str):
    if name in ("ImuSample", "SampleBuilder"):
        from . import samples

        return getattr(samples, name)
    if name == "MtiSession":
        from . import session

        return session.MtiSession
    raise AttributeError(f"module 'bridge.xsens' has no attribute {name!r}")
