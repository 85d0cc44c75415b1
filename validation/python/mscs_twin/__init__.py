"""The MSCS digital twin's bench from Python: scenes rendered to NumPy arrays with exact truth.

    import mscs_twin
    bench = mscs_twin.Bench.default()
    frame = bench.render(0)          # frame.left: H x W x 3 uint8 RGB, frame.depth_left: mm

Frames and units: docs/python.md. Errors in the input are mscs_twin.InputError (a ValueError)
with the command line's one-line messages.
"""
from ._core import Bench, Frame, InputError, pipeline, score

__all__ = ["Bench", "Frame", "InputError", "pipeline", "score"]
