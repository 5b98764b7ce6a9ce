"""Fault injections for drills and tests: one table of every kind, and the parser of
``KIND@N`` specs.

N is a frame index, counted from 0: the rig's N-th sensor frame, which is also the host
loop's cycle N (one frame read per cycle). Rig-side kinds are applied by the rig model
(`maglev_hil.rig.Rig`); host-side kinds by the run command, never by the rig.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Literal

from firmware_protocol import Fault

Side = Literal["rig", "host"]

#: rig-fault: the fault bits the rig latches (a bad stream: SPEC §5).
RIG_FAULT_BITS = int(Fault.BAD_STREAM)
#: knock: where the disc is knocked to [m].
KNOCK_X1_M = 0.015
#: host-stall: how long the host sleeps in that cycle [s].
HOST_STALL_S = 0.020
#: controller-blowup: what the controller outputs [V].
CONTROLLER_BLOWUP_V = 1e6


@dataclass(frozen=True)
class InjectionKind:
    name: str
    side: Side
    description: str


#: Every injection kind, in the order help texts list them.
INJECTIONS: tuple[InjectionKind, ...] = (
    InjectionKind("sensor-nan", "rig", "from frame N on the position reads NaN, sensor-valid "
                                       "bit clear"),
    InjectionKind("stuck", "rig", "from frame N on the position repeats its frame-N value"),
    InjectionKind("silence", "rig", "from frame N on the rig sends no frames"),
    InjectionKind("rig-fault", "rig", f"at frame N the rig latches fault 0x{RIG_FAULT_BITS:02x} "
                                      "(FAULTED, 0 V)"),
    InjectionKind("knock", "rig", f"at frame N the disc is knocked to x1 = "
                                  f"{KNOCK_X1_M * 1e3:+g} mm, at rest"),
    InjectionKind("rig-disarm", "rig", "at frame N the rig drops ARMED (IDLE, 0 V, not-armed "
                                       "frames)"),
    InjectionKind("host-stall", "host", f"in cycle N the host sleeps "
                                        f"{HOST_STALL_S * 1e3:g} ms between read and write"),
    InjectionKind("controller-nan", "host", "from cycle N on the controller outputs NaN"),
    InjectionKind("controller-blowup", "host", f"from cycle N on the controller outputs "
                                               f"{CONTROLLER_BLOWUP_V:g} V"),
)

KINDS: dict[str, InjectionKind] = {k.name: k for k in INJECTIONS}
RIG_KINDS = frozenset(k.name for k in INJECTIONS if k.side == "rig")
HOST_KINDS = frozenset(k.name for k in INJECTIONS if k.side == "host")

_SPEC = re.compile(r"([a-z-]+)@([0-9]{1,18})")
_QUOTE_MAX = 40


def format_kinds() -> str:
    """The kinds as one comma-separated list, in table order."""
    return ", ".join(k.name for k in INJECTIONS)


def describe_kinds() -> str:
    """One line per kind: name, side, what it does."""
    width = max(len(k.name) for k in INJECTIONS)
    return "\n".join(f"{k.name:<{width}}  {k.side:<4}  {k.description}" for k in INJECTIONS)


def _quote(spec: str) -> str:
    return repr(spec if len(spec) <= _QUOTE_MAX else spec[:_QUOTE_MAX] + "...")


def parse_injections(specs: Iterable[str], n_frames: int | None = None) -> dict[str, int]:
    """{kind: N} from ``KIND@N`` strings, rig- and host-side alike.

    ValueError (one line naming the spec and listing every kind) on a malformed spec, an
    unknown kind, a kind given twice, or (with `n_frames`, the run's frame count) an index
    at or past the end of the run.
    """
    out: dict[str, int] = {}
    for spec in specs:
        m = _SPEC.fullmatch(spec)
        if m is None:
            why = "expected KIND@N, N a frame index"
        elif m[1] not in KINDS:
            why = f"unknown kind {m[1]!r}"
        elif m[1] in out:
            why = f"{m[1]} given twice"
        elif n_frames is not None and int(m[2]) >= n_frames:
            why = f"frame {int(m[2])} is past the end of the run (frames 0..{n_frames - 1})"
        else:
            out[m[1]] = int(m[2])
            continue
        raise ValueError(f"bad injection {_quote(spec)}: {why} (kinds: {format_kinds()})")
    return out


def rig_side(injections: Mapping[str, int]) -> dict[str, int]:
    """The injections the rig applies."""
    return {k: v for k, v in injections.items() if k in RIG_KINDS}


def host_side(injections: Mapping[str, int]) -> dict[str, int]:
    """The injections the run command applies."""
    return {k: v for k, v in injections.items() if k in HOST_KINDS}
