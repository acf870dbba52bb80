"""Where the window's keys come from: Psychtoolbox's keyboard queue, else glfw's key callback.

:class:`KbQueueKeys` is the keyboard queue PsychoPy and Psychtoolbox read (``PsychHID``'s
``KbQueue``, PyPI ``psychtoolbox``): a thread of PsychHID's own takes every key event of every
keyboard from the X server (XInput2) and stamps it with the event's time, on Psychtoolbox's
clock ``GetSecs`` (on Linux ``CLOCK_REALTIME``, as ``time.time``). The window flips on glfw's
clock (``glfw.get_time``: ``CLOCK_MONOTONIC`` less glfw's start), so every stamp is moved to it
by the offset between the two clocks (:func:`study.presentation.clock.clock_offset`), measured
anew at each read: a step of the wall clock (NTP) between reads moves no stamp.
A stamp does not wait for a poll: it is the X server's time of the event, whenever it is read.

Where ``psychtoolbox`` does not load (not installed, ``libjack`` missing, no keyboard), the
window stamps keys in glfw's key callback (:data:`GLFW_BACKEND`); each trial row names the
backend that stamped its keys (``key_backend``) and the clock of the stamps (``key_clock``).
"""

from __future__ import annotations

from dataclasses import dataclass

import glfw

from study.presentation.clock import clock_offset

#: glfw's key callback: events handed over when glfw polls (before and after each swap, and during a paced wait).
GLFW_BACKEND = "glfw key callback (polled before and after each swap)"
#: Psychtoolbox's keyboard queue: the X server's time of each event.
KBQUEUE_BACKEND = "psychtoolbox KbQueue (PsychHID, X server event times)"
#: The clock of every key stamp, whatever the backend: the flips' clock.
KEY_CLOCK = "glfw.get_time (s)"
#: ``key_backend`` choices: the queue where it loads, else the callback (``auto``), or one of them.
KEY_BACKENDS = ("auto", "psychtoolbox", "glfw")
#: Characters PsychHID reports (``CookedKey``) for the keys the window names by word.
NAMED_CHARACTERS = {27: "escape", 32: "space", 13: "return"}
INSTALL_HINT = "pip install 'thaumatrope[keys]' and apt-get install libjack-jackd2-0"


@dataclass(frozen=True)
class Key:
    """One key event: its name (``"r"``, ``"3"``, ``"escape"``), whether it is an auto-repeat, its
    stamp (:data:`KEY_CLOCK`)."""

    name: str
    repeat: bool
    time_s: float


def key_name(cooked: int, keycode: int) -> str:
    """The window's name of a key PsychHID reports: the names glfw's callback gives (``"r"``, ``"3"``,
    ``"escape"``, ``"space"``, ``"return"``), ``key<X keycode>`` for a key without a character.

    PsychHID's ``Keycode`` on Linux is the X keycode plus one; glfw names a key by its X keycode
    (its scancode) in the keyboard's layout, unshifted.
    """
    if cooked in NAMED_CHARACTERS:
        return NAMED_CHARACTERS[cooked]
    name = glfw.get_key_name(glfw.KEY_UNKNOWN, keycode - 1)
    name = name.decode() if isinstance(name, bytes) else name
    return name.lower() if name else f"key{keycode - 1}"


class KbQueueKeys:
    """PsychHID's keyboard queues, one per keyboard, started; :meth:`take` reads their key presses."""

    backend = KBQUEUE_BACKEND

    def __init__(self) -> None:
        """RuntimeError (with the reason) where psychtoolbox does not load or finds no keyboard."""
        try:
            from psychtoolbox import GetSecs, hid
        except (ImportError, OSError) as error:  # not installed; its audio module's libjack missing
            raise RuntimeError(f"psychtoolbox does not load ({error}; {INSTALL_HINT})") from None
        self.get_secs = GetSecs
        indices, names, _ = hid.get_keyboard_indices()
        if not indices:
            raise RuntimeError("psychtoolbox finds no keyboard")
        self.keyboards = []
        try:
            for index in indices:
                keyboard = hid.Keyboard(int(index))
                keyboard.queue_start()
                self.keyboards.append(keyboard)
        except Exception as error:
            self.close()
            raise RuntimeError(f"psychtoolbox cannot open a keyboard queue ({error})") from None
        self.names = list(names)

    def take(self) -> list[Key]:
        """Every key press queued since the last call, in time order, stamped on glfw's clock."""
        events = []
        for keyboard in self.keyboards:
            while True:
                event, _ = keyboard.queue_get_event()
                if not isinstance(event, dict):  # an empty array when the queue is empty
                    break
                if event["Pressed"]:
                    events.append(event)
        if not events:
            return []
        offset, _ = clock_offset(glfw.get_time, self.get_secs)
        events.sort(key=lambda e: e["Time"])
        return [Key(key_name(int(e["CookedKey"]), int(e["Keycode"])), False, e["Time"] - offset) for e in events]

    def close(self) -> None:
        """Stop and release every queue."""
        for keyboard in self.keyboards:
            keyboard.queue_stop()
            keyboard._release_queue()
        self.keyboards = []


def open_key_queue(choice: str) -> tuple[KbQueueKeys | None, str | None]:
    """The keyboard queue for ``choice`` (:data:`KEY_BACKENDS`) and, where it is None, why (None: ``glfw`` chosen).

    ``auto``: the queue where psychtoolbox loads; ``psychtoolbox``: the queue or RuntimeError; ``glfw``: none.
    """
    if choice not in KEY_BACKENDS:
        raise ValueError(f"key backend {choice!r}: one of {KEY_BACKENDS}")
    if choice == "glfw":
        return None, None
    try:
        return KbQueueKeys(), None
    except RuntimeError as error:
        if choice == "psychtoolbox":
            raise
        return None, str(error)
