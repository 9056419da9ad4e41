"""EMA formats, the ``Recording`` model and BVH/EST writers (no Blender needed).

This package never imports ``bpy``: it runs and is tested in any Python.

    >>> from ema_rig.ema_bvh import read_recording, write_bvh
    >>> rec = read_recording("fsew0_001.ema")          # any supported format
    >>> rec.coils, rec.sample_rate, rec.positions.shape  # (F, C, 3) mm, canonical axes
    >>> write_bvh(rec, "fsew0_001.bvh")
"""

from .ag500_model import forward_amplitudes
from .bvh import BvhWriteReport, read_bvh, write_bvh
from .carstens import Amplitudes, read_amplitudes, read_pos
from .carstens_text import read_carstens_text
from .carstens_write import write_pos
from .errors import EmaFormatError
from .est import EstTrack, read_est, read_est_track
from .est_write import write_est
from .layout_spec import Layout
from .layouts import est_to_recording
from .ndi import read_ndi_tsv
from .processing import fill_gaps, head_correct, lowpass, process, resample
from .readers import FORMATS, read_recording, sniff_format
from .recording import Recording
from .solver import solve_amplitude_file, solve_amplitudes, write_amp

__all__ = [
    "Amplitudes",
    "BvhWriteReport",
    "EmaFormatError",
    "EstTrack",
    "FORMATS",
    "Layout",
    "Recording",
    "est_to_recording",
    "fill_gaps",
    "forward_amplitudes",
    "head_correct",
    "lowpass",
    "process",
    "read_amplitudes",
    "read_bvh",
    "read_carstens_text",
    "read_est",
    "read_est_track",
    "read_ndi_tsv",
    "read_pos",
    "read_recording",
    "resample",
    "sniff_format",
    "solve_amplitude_file",
    "solve_amplitudes",
    "write_bvh",
    "write_amp",
    "write_est",
    "write_pos",
]
