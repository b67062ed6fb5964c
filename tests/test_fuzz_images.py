"""Fuzzing the thermal-image readers (issue 8, item 4): FLIR FFF, SEQ, radiometric JPEG, .npy.

Mutated valid files (``tests/fuzzing.py``) read by :func:`fieldsense.io.thermal.read_image`:
each is read or refused with one ``InputError`` line, in bounded time. Seeded.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fuzzing

CASES = {"fff": 500, "seq": 300, "flir-jpeg": 400, "npy": 300}


@pytest.fixture(scope="module")
def seeds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    return fuzzing.seeds(str(tmp_path_factory.mktemp("seeds")))


@pytest.mark.parametrize("name", list(CASES))
def test_mutated_images_are_read_or_refused_in_one_line(
    name: str, seeds: dict[str, bytes], tmp_path: Path
) -> None:
    fuzzing.assert_handled(name, seeds, CASES[name], tmp_path)


def test_seq_frame_of_size_zero_is_refused_at_once(seeds: dict[str, bytes], tmp_path: Path) -> None:
    """A frame header whose record directory is empty at offset 0 declares 0 bytes:
    ``flirpy``'s frame scan would never advance; the guard's pre-check refuses it."""
    from fieldsense.errors import InputError
    from fieldsense.io.thermal import read_image

    frame = seeds["fff"]
    broken = bytearray(frame)
    broken[0x18:0x20] = bytes(8)  # record_dir_offset = record_count = 0
    path = tmp_path / "f.seq"
    path.write_bytes(frame + bytes(broken) + frame)
    with pytest.raises(InputError, match=r"f\.seq: corrupt FLIR SEQ file \(frame 1 at byte"):
        read_image(path, frame=0)
