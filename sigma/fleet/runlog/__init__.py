"""The run log: what a fleet run writes (`recorder`, to the MCAP file `mcapfile` and a live view
`live`), in which channels (`channels`, with the project's own message types in `schema` and
their vectorized encoder in `wire`), how it is read back (`reader`) and the Foxglove layout
that shows it (`layout`). Nothing here knows how the robots are driven.
"""

from .channels import TOPICS, frame_names
from .recorder import NullRecorder, Recorder

__all__ = ["TOPICS", "NullRecorder", "Recorder", "frame_names"]
