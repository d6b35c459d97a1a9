# Type stubs of the compiled module (src/lib.rs); maturin puts them in the wheel.
from os import PathLike
from typing import Any, Optional, Sequence, Union

import numpy as np
import numpy.typing as npt

_Path = Union[str, PathLike[str]]
_Objects = Sequence[dict[str, Any]]

class Error(ValueError): ...
class PlausibilityWarning(UserWarning): ...

class Trajectory:
    t: npt.NDArray[np.float64]
    pq: npt.NDArray[np.float64]
    gripper: Optional[npt.NDArray[np.float64]]
    segment: npt.NDArray[np.uint32]
    notes: list[str]
    moved_frames: int
    squashed_transfers: int
    limited_windows: int

class Program:
    def adapt(
        self,
        start_pq: Optional[npt.ArrayLike],
        objects: _Objects,
        rate: Optional[float] = None,
        **options: Any,
    ) -> Trajectory: ...
    def save(self, path: _Path) -> None: ...
    @staticmethod
    def load(path: _Path) -> Program: ...
    @property
    def segments(self) -> list[dict[str, Any]]: ...
    @property
    def has_gripper(self) -> bool: ...
    @property
    def duration(self) -> float: ...

def learn(
    t: npt.ArrayLike,
    pq: npt.ArrayLike,
    objects: _Objects,
    gripper: Optional[npt.ArrayLike] = None,
    start_pq: Optional[npt.ArrayLike] = None,
    **options: Any,
) -> Program: ...
