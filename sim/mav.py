"""MAVLink plumbing for the sim: the autopilot package's encoder and parser (one of each
per link, MAVLink 2; see :mod:`autopilot_shim.mav`), so both ends of TCP 4560 share one
framing, one fast path for the HIL pair and one way of counting bad input."""

from __future__ import annotations

from autopilot_shim.mav import FAST_IDS, Encoder, FastCodec, Parser, mavlink

__all__ = ["mavlink", "Encoder", "FastCodec", "Parser", "FAST_IDS"]
