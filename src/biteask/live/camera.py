"""The robot's camera as a meal's plate images (``biteask session --camera``).

Each bite takes a fresh frame when it starts (the first frame the camera
publishes after it is asked), saves it next to the log
(``meal.db.frames/bite-1.jpg``, written durably before it is named in the
log), and the session logs it as the bite's image (path and SHA-256) before
anything else happens. A resumed session takes a bite's image from the log
and the saved file, never a new frame. There is no fixed number of bites:
the meal goes on until the person says it is done or stops. As with a folder
of images, nothing says what is on the plate.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from biteask.errors import BiteaskInputError
from biteask.live.session_data import Bite, unknown_bite
from biteask.paths import write_durably

#: The first bytes of the frame formats a camera may send, and the suffix they are saved with.
FRAME_SUFFIXES: tuple[tuple[bytes, str], ...] = (
    (b"\xff\xd8\xff", ".jpg"),
    (b"\x89PNG\r\n\x1a\n", ".png"),
)


@runtime_checkable
class Camera(Protocol):
    """Where frames come from: the robot's camera topic (:class:`RosbridgeRobot`)."""

    async def next_frame(self) -> bytes:
        """The image bytes of the next frame."""
        ...


def frames_folder(db: Path) -> Path:
    """Where a session's frames are saved: ``meal.db.frames`` next to ``meal.db``."""
    return db.with_name(db.name + ".frames")


@dataclass(frozen=True)
class CameraBites:
    """A meal's bites from a camera: one fresh frame per bite, saved in ``frames``."""

    camera: Camera
    frames: Path

    async def take(self, number: int) -> Bite:
        """Bite ``number``'s plate image: the next frame, saved durably in the frames folder."""
        data = await self.camera.next_frame()
        suffix = next((s for magic, s in FRAME_SUFFIXES if data.startswith(magic)), None)
        if suffix is None:
            raise BiteaskInputError(
                "--camera", f"frame for bite {number} is not a JPEG or PNG image ({data[:8]!r})"
            )
        path = self.frames / f"bite-{number}{suffix}"
        write_durably(path, data)
        return unknown_bite(f"bite-{number}", "camera", path, hashlib.sha256(data).hexdigest())

    def saved(self, number: int, event: Mapping[str, Any]) -> Bite:
        """Bite ``number``'s plate image as the log holds it (the saved frame, checked)."""
        path = Path(str(event["path"]))
        if not path.is_file():
            raise BiteaskInputError("--resume", f"the frame of bite {number} ({path}) is missing")
        sha256 = hashlib.sha256(path.read_bytes()).hexdigest()
        if sha256 != event["sha256"]:
            raise BiteaskInputError("--resume", f"the frame of bite {number} ({path}) has changed")
        return unknown_bite(f"bite-{number}", "camera", path, sha256)
