"""The native half of robot_calib (crates/python/src/lib.rs); use the functions of robot_calib."""

from typing import List, Optional, Sequence, Tuple

class CalibrationError(RuntimeError):
    """A run that could not be done: the one line the CLI prints after ``error:``."""

def run(
    session: str, out: Optional[str] = None, jobs: Optional[int] = None, force: bool = False
) -> str: ...
def compare(out_a: str, out_b: str, alpha: float = 0.05, marker: bool = False) -> str: ...
def fleet_list(root: str, out: str) -> str: ...
def fleet_run_entry(listing: str, index: int, force: bool = False) -> str: ...
def fleet_finish(listing: str, rows: List[str]) -> str: ...
def write_centres_session(
    dir: str,
    robot: str,
    joints: bytes,
    shape: Tuple[int, int],
    centres: bytes,
    *,
    scans: Optional[Sequence[str]] = None,
    frames: Optional[Sequence[str]] = None,
    joint_unit: str = "rad",
    sigma: Optional[Sequence[float]] = None,
    groups: Optional[Sequence[str]] = None,
    settings: str = "{}",
    base_link: Optional[str] = None,
    tip_link: Optional[str] = None,
    marker: Optional[Sequence[float]] = None,
    force: bool = False,
) -> int: ...
