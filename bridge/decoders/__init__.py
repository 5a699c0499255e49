"""Game-telemetry decoders: one module per protocol, a registry, and auto-detection.

* :data:`DECODERS`: protocol name (as on the command line, ``--format``) -> decoder class.
  ``forza`` and ``f1`` live in :mod:`bridge.decoders.forza` and :mod:`bridge.decoders.f1`
  and are imported on first use; where such a module is missing, looking it up raises
  :class:`DecoderUnavailableError` naming the file.
* :func:`make_decoder`: a fresh decoder by name (``auto`` included).
* :func:`detect`: the protocol of one datagram by magic, header and size, or None.
* :class:`AutoDecoder` (name ``auto``): detects every datagram and hands it to a
  per-protocol decoder instance that keeps its state; counts datagrams per protocol.

Detection order (first match wins): magic ``BNG1`` (BeamNG, 88 bytes), ``CSIM`` (native,
84 bytes), ``LFST`` (LFS OutSim2 with header); the EA F1 header (u16 packetFormat
2018-2030, for 2023+ the gameYear byte = packetFormat - 2000 and packetId < 16; for
2018-2022 packetId < 16 at byte 5 and a size that is none of the fixed sizes); then the
fixed sizes: Forza 232 / 311 / 324 / 331, DiRT 264, LFS OutSim 64 / 68.
"""

from __future__ import annotations

import importlib
import struct
from collections import Counter
from collections.abc import Iterator, Mapping

from bridge.decoders.base import DecodeError, Decoder
from bridge.decoders.beamng import BeamNGDecoder
from bridge.decoders.dirt import DirtDecoder
from bridge.decoders.native import NativeDecoder
from bridge.decoders.outsim import OutSimDecoder
from washout.messages import VehicleState

__all__ = ["DECODERS", "AutoDecoder", "DecodeError", "Decoder", "DecoderUnavailableError",
           "detect", "make_decoder"]

FORZA_SIZES = frozenset({232, 311, 324, 331})
DIRT_SIZE = 264
OUTSIM_SIZES = frozenset({64, 68})
_FIXED_SIZES = FORZA_SIZES | OUTSIM_SIZES | {DIRT_SIZE}
_F1_HEADER = struct.Struct("<HBBBBB")  # packetFormat, gameYear, major, minor, version, id


class DecoderUnavailableError(ImportError):
    """A registered protocol whose module is not installed (yet)."""


_LAZY: dict[str, tuple[str, str]] = {
    "forza": ("bridge.decoders.forza", "ForzaDecoder"),
    "f1": ("bridge.decoders.f1", "F1Decoder"),
}


class _Registry(Mapping[str, type]):
    """name -> decoder class; the ``forza`` and ``f1`` modules are imported on access."""

    def __init__(self, eager: dict[str, type], lazy: dict[str, tuple[str, str]]) -> None:
        self._eager = dict(eager)
        self._lazy = dict(lazy)

    def __getitem__(self, name: str) -> type:
        if name in self._eager:
            return self._eager[name]
        if name not in self._lazy:
            raise KeyError(name)
        module_name, class_name = self._lazy[name]
        try:
            module = importlib.import_module(module_name)
            cls = getattr(module, class_name)
        except (ImportError, AttributeError) as exc:
            path = module_name.replace(".", "/") + ".py"
            raise DecoderUnavailableError(
                f"the {name!r} decoder ({class_name} in {path}) is not available: {exc}"
            ) from exc
        self._eager[name] = cls
        return cls

    def __iter__(self) -> Iterator[str]:
        yield from self._eager
        yield from (n for n in self._lazy if n not in self._eager)

    def __len__(self) -> int:
        return len(set(self._eager) | set(self._lazy))

    def __contains__(self, name: object) -> bool:
        return name in self._eager or name in self._lazy


DECODERS: Mapping[str, type] = _Registry(
    {"dirt": DirtDecoder, "beamng": BeamNGDecoder, "outsim": OutSimDecoder,
     "native": NativeDecoder},
    _LAZY,
)
"""Protocol name -> decoder class (``forza``, ``f1`` resolved on first access)."""


def _is_f1(datagram: bytes) -> bool:
    if len(datagram) < 24:
        return False
    fmt, year, _major, _minor, _version, packet_id = _F1_HEADER.unpack_from(datagram)
    if not 2018 <= fmt <= 2030:
        return False
    if fmt >= 2023:  # no F1 23-25 packet has one of the fixed sizes of other games
        return year == fmt - 2000 and packet_id < 16 and len(datagram) not in _FIXED_SIZES
    # F1 2018-2022: no gameYear byte, packetId at byte 5; too weak a test for datagrams
    # of the fixed sizes below (a DiRT float could start with such bytes)
    return datagram[5] < 16 and len(datagram) not in _FIXED_SIZES


def detect(datagram: bytes) -> str | None:
    """The protocol name of one datagram, or None when it is none we know.

    See the module docstring for the order; the check is cheap (no full decode).
    """
    n = len(datagram)
    head = bytes(datagram[:4])
    if head == b"BNG1" and n == 88:
        return "beamng"
    if head == b"CSIM" and n == 84:
        return "native"
    if head == b"LFST":
        return "outsim" if OutSimDecoder().matches(datagram) else None
    if _is_f1(datagram):
        return "f1"
    if n in FORZA_SIZES:
        return "forza"
    if n == DIRT_SIZE:
        return "dirt"
    if n in OUTSIM_SIZES:
        return "outsim"
    return None


def make_decoder(name: str) -> Decoder:
    """A new decoder for a protocol name (``auto`` or a key of :data:`DECODERS`).

    Raises
    ------
    ValueError
        Unknown name (the message lists the known ones).
    DecoderUnavailableError
        A known protocol whose module is missing.
    """
    if name == AutoDecoder.name:
        return AutoDecoder()
    if name not in DECODERS:
        known = ", ".join(["auto", *DECODERS])
        raise ValueError(f"unknown telemetry format {name!r}; known: {known}")
    return DECODERS[name]()


class AutoDecoder:
    """Detects the protocol of every datagram and delegates (name ``auto``).

    One decoder instance per protocol, created on its first datagram, keeps its own state
    (a stream may switch games). :attr:`counts` counts datagrams per detected protocol;
    :attr:`protocol` is the last one seen.
    """

    name = "auto"

    def __init__(self) -> None:
        self._decoders: dict[str, Decoder] = {}
        self.counts: Counter[str] = Counter()
        self.protocol: str | None = None

    def matches(self, datagram: bytes) -> bool:
        """True when :func:`detect` recognises the datagram."""
        return detect(datagram) is not None

    def reset(self) -> None:
        """Reset every per-protocol decoder (the counts stay)."""
        for decoder in self._decoders.values():
            decoder.reset()

    def prepare_next(self) -> None:
        """The last protocol's decoder makes its next packet's arrays, where it can
        (see :meth:`bridge.decoders.native.NativeDecoder.prepare_next`)."""
        decoder = self._decoders.get(self.protocol) if self.protocol is not None else None
        prepare = getattr(decoder, "prepare_next", None)
        if prepare is not None:
            prepare()

    def warm_up(self) -> None:
        """Create every available protocol's decoder now (importing its module and
        compiling or loading its kernels, :mod:`bridge.warmup`), not on its first
        datagram: the native decoder's kernels cost a live tick ~6-10 s to compile (the
        first ``make demo`` on a fresh clone), ~50 ms to load from the cache."""
        for name in DECODERS:
            try:
                self.decoder_for(name)
            except DecoderUnavailableError:
                continue  # decode() names it if such a datagram ever comes

    def decoder_for(self, name: str) -> Decoder:
        """The per-protocol decoder instance (created on first use)."""
        if name not in self._decoders:
            self._decoders[name] = make_decoder(name)
        return self._decoders[name]

    def decode(self, datagram: bytes, t_recv: float) -> VehicleState | None:
        """Detect, then decode with that protocol's decoder.

        Raises
        ------
        DecodeError
            Unrecognised datagram, a protocol whose decoder is unavailable, or the
            protocol decoder's own DecodeError (any other exception from a decoder is
            wrapped in DecodeError too: the loop must go on).
        """
        name = detect(datagram)
        if name is None:
            raise DecodeError(f"unrecognised datagram ({len(datagram)} bytes, "
                              f"starts {bytes(datagram[:4])!r})")
        self.counts[name] += 1
        self.protocol = name
        try:
            decoder = self.decoder_for(name)
        except DecoderUnavailableError as exc:
            raise DecodeError(str(exc)) from exc
        try:
            return decoder.decode(datagram, t_recv)
        except DecodeError:
            raise
        except Exception as exc:  # a decoder bug must not stop the loop
            raise DecodeError(f"{name} decoder failed: {type(exc).__name__}: {exc}") from exc
