"""Files <-> arrays: the files a road-perception pipeline deals with, one reader and one writer per kind.

=====================  ====================================================================================
module                 what it reads and writes
=====================  ====================================================================================
``io.images``          any image through OpenCV (:func:`read_image` / :func:`write_image`, safe for non-ASCII
                       paths), colour images as float RGB (:func:`read_rgb` / :func:`write_rgb`)
``io.depth``           16-bit millimetre depth PNGs; :func:`read_depth` picks PNG / ``.npy`` / ``.bin``
``io.disparity``       KITTI 16-bit stereo disparity PNGs
``io.calib``           KITTI calib files (``P2`` ...), camera matrices from them or from 3x3 text / ``.npy``
``io.camera``          :func:`check_camera_matrix`: the one camera-matrix check (numpy and torch)
``io.arrays``          ``.npy`` and raw ``.bin`` arrays
``io.normal_maps``     16-bit normal-map PNGs (the 3F2N encoding)
``io.tensors``         arrays -> batched tensors and back (kornia's conversions)
``io.files``           the path type, the existence check, the folder flush of atomic writes
=====================  ====================================================================================

Conventions:

- Every reader raises :class:`FileNotFoundError` naming the path when the file is missing, and
  :class:`ValueError` naming the file when its content is not what was expected (``cv2.imread`` silently returns
  ``None`` for corrupt or truncated files; we turn that into an error).
- Depth is in metres, ``float32``, shape ``(H, W)``; ``0`` marks an invalid pixel (no measurement).
- Images are ``float32`` ``(H, W, 3)`` in ``[0, 1]``, RGB order (OpenCV's BGR is converted on the way in/out).
- The ``to_tensor_*`` helpers add the batch/channel axes kornia-style functions expect.

OpenCV is imported on first use of an image reader or writer, so ``import sne_kornia.io`` stays light.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from sne_kornia._lazy import lazy_names

from .arrays import read_array, write_array
from .calib import camera_matrix_from_calib, read_camera_matrix, read_kitti_calib, write_kitti_calib
from .camera import check_camera_matrix
from .depth import DEPTH_U16_MAX_M, DEPTH_U16_SCALE, decode_depth_u16, read_depth, read_depth_u16, write_depth_u16
from .disparity import DISPARITY_U16_SCALE, read_disparity_u16, write_disparity_u16
from .files import PathLike
from .images import read_image, read_rgb, read_single_channel, write_image, write_rgb
from .normal_maps import read_normals_u16, write_normals_u16

if TYPE_CHECKING:  # loaded on first use (see __getattr__): the rest of io needs neither torch nor kornia
    from .tensors import to_numpy_image, to_tensor_camera_matrix, to_tensor_depth, to_tensor_image

_TENSORS = ("to_numpy_image", "to_tensor_camera_matrix", "to_tensor_depth", "to_tensor_image")

__all__ = [
    "PathLike",
    "read_image",
    "write_image",
    "read_single_channel",
    "read_depth_u16",
    "decode_depth_u16",
    "write_depth_u16",
    "read_disparity_u16",
    "write_disparity_u16",
    "read_kitti_calib",
    "write_kitti_calib",
    "camera_matrix_from_calib",
    "read_camera_matrix",
    "check_camera_matrix",
    "read_array",
    "write_array",
    "read_rgb",
    "write_rgb",
    "read_depth",
    "read_normals_u16",
    "write_normals_u16",
    "to_tensor_depth",
    "to_tensor_image",
    "to_tensor_camera_matrix",
    "to_numpy_image",
    "DEPTH_U16_SCALE",
    "DISPARITY_U16_SCALE",
    "DEPTH_U16_MAX_M",
]


__getattr__, __dir__ = lazy_names(__name__, dict.fromkeys(_TENSORS, f"{__name__}.tensors"), globals())
