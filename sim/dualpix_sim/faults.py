"""Fault injection for the virtual board: damage, lose, delay or duplicate frames on the link,
stall or reset the board, make its port vanish and come back.

A plan is a comma-separated list of ``KIND@N`` or ``KIND@N:SECONDS``. ``N`` counts from 0, retries
included: for the request faults it is the N-th MEASURE frame the board receives, for the answer
faults the N-th RESULT frame it sends. Frames of other types pass untouched, so a plan is
independent of the handshake. Every fault fires once.

Request faults (host -> board), at the N-th MEASURE:

- ``flip-in``: flip one bit in the middle of the frame;
- ``drop-in``: drop one byte from the middle of the frame;
- ``lose-in``: drop the whole frame;
- ``stall:S``: stop reading the link for S seconds (requests wait in the tty; answered after);
- ``reset``: drop the frame and reboot the board (power-on state, boot INFO);
- ``vanish:S``: drop the frame, close the pty (the port disappears; the ``--link`` symlink is
  removed), and S seconds later open a new one (the symlink points to it) and reboot.

Answer faults (board -> host), at the N-th RESULT:

- ``flip``, ``drop``, ``lose``: as above, on the answer;
- ``dup``: send the answer twice;
- ``late:S``: hold the answer back until just after the next RESULT (so it reaches the host
  while it waits for a later answer), or for S seconds if no RESULT comes sooner.

In a plane stream (BATCH_START) there are no MEASUREs or RESULTs: N counts the STREAM_BATCH
frames the board sends; the answer faults hit that batch, ``stall`` holds the board's output for
S seconds, ``reset`` and ``vanish`` drop the batch and reboot or close the port. Three faults
are the DLP's or the board's, not the link's:

- ``extra-edge``: a spurious pulse on the trigger input halfway into the 7th plane of the N-th
  packed frame the board sees (a glitch on the cable): every later reading of that stream
  belongs to the plane before.
- ``replay``: at the N-th plane stream armed while a packed frame is on the screen (0: the
  first), the DLP plays that frame once more from its first plane (the stream began just before
  a frame's first trigger): the board's edge count runs a whole frame ahead of the host's, with
  every count and spacing as it should be.
- ``burst``: at the N-th plane stream armed while a packed frame is on the screen, its first
  two edges reach the firmware at one poll (a busy board): the first is missed, so its batches
  begin one edge on, the first flagged as overrun.
"""

from dataclasses import dataclass, field

REQUEST_FAULTS = ("flip-in", "drop-in", "lose-in", "stall", "reset", "vanish")
ANSWER_FAULTS = ("flip", "drop", "lose", "dup", "late")
TRIGGER_FAULTS = ("extra-edge", "replay", "burst")
TIMED = ("stall", "vanish", "late")
DEFAULT_SECONDS = {"stall": 1.0, "vanish": 0.5, "late": 1.0}


class FaultSpecError(ValueError):
    """A fault plan that does not parse; the message shows the right form."""


@dataclass(frozen=True)
class Fault:
    kind: str
    at: int
    seconds: float = 0.0


@dataclass
class FaultPlan:
    """Faults keyed by the frame index they hit; ``fired`` logs what happened, in order."""

    faults: list[Fault] = field(default_factory=list)
    fired: list[Fault] = field(default_factory=list)

    @classmethod
    def parse(cls, spec: str | None) -> "FaultPlan":
        faults = []
        for item in filter(None, (part.strip() for part in (spec or "").split(","))):
            kind, at_sign, rest = item.partition("@")
            if not at_sign or kind not in REQUEST_FAULTS + ANSWER_FAULTS + TRIGGER_FAULTS:
                raise FaultSpecError(
                    f"fault {item!r}: write KIND@N or KIND@N:SECONDS with KIND one of "
                    f"{', '.join(REQUEST_FAULTS + ANSWER_FAULTS + TRIGGER_FAULTS)}"
                )
            index, colon, seconds = rest.partition(":")
            try:
                at = int(index)
                wait = float(seconds) if colon else DEFAULT_SECONDS.get(kind, 0.0)
            except ValueError:
                raise FaultSpecError(f"fault {item!r}: N must be an integer, S seconds") from None
            if at < 0 or wait < 0 or (colon and kind not in TIMED):
                raise FaultSpecError(
                    f"fault {item!r}: N >= 0; only {', '.join(TIMED)} take :SECONDS"
                )
            faults.append(Fault(kind, at, wait))
        return cls(faults)

    def take(self, kinds: tuple[str, ...], index: int) -> list[Fault]:
        """The faults of these kinds due at ``index``, removed from the plan and logged."""
        due = [f for f in self.faults if f.at == index and f.kind in kinds]
        for fault in due:
            self.faults.remove(fault)
            self.fired.append(fault)
        return due

    def __bool__(self) -> bool:
        return bool(self.faults)


def flip_bit(frame: bytes) -> bytes:
    """One bit flipped in the middle byte of an encoded frame (never into a 0x00 delimiter)."""
    out = bytearray(frame)
    i = len(out) // 2
    out[i] ^= 0x04 if out[i] != 0x04 else 0x08
    return bytes(out)


def drop_byte(frame: bytes) -> bytes:
    """The frame with its middle byte left out."""
    i = len(frame) // 2
    return frame[:i] + frame[i + 1 :]
