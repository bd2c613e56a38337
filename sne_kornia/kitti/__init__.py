"""The KITTI road benchmark: its metrics, its bird's-eye view, its ground truth and result files, the submission.

===========================  ===========================================================================
module                       what
===========================  ===========================================================================
``kitti.metric``             MaxF / AP / PRE / REC over the devkit's 256 thresholds (:class:`KittiRoadMetric`)
``kitti.bev``                the BEV grid and the transform of perspective maps into it (:class:`BirdsEyeView`)
``kitti.ground_truth``       ``gt_image_2`` colours <-> labels (:func:`decode_kitti_gt`, :func:`encode_kitti_gt`)
``kitti.results``            result names (``um_road_000000.png``), probability maps, their calib files
``kitti.submission``         the BEV PNGs (and zip) the benchmark server takes (:func:`write_submission`)
``kitti.evaluate``           a result folder scored against ``gt_image_2`` (:func:`evaluate_kitti`)
===========================  ===========================================================================

The KITTI road *data set* (frames as samples for training) is :class:`sne_kornia.data.KittiRoad`; the calib files
are read by :func:`sne_kornia.io.read_kitti_calib`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from sne_kornia._lazy import lazy_names

if TYPE_CHECKING:  # for type checkers and IDEs; at run time they load on first use (see __getattr__)
    from .bev import INTERPOLATIONS, KITTI_BEV_GRID, BevGrid, BirdsEyeView, road_to_image_homography, to_bev
    from .evaluate import evaluate_kitti
    from .ground_truth import decode_kitti_gt, encode_kitti_gt, find_gt_dir, kitti_gt_masks, read_kitti_gt
    from .metric import KittiRoadMetric, kitti_road_metrics
    from .results import calib_path_for, parse_result_name, read_probability_map, result_files
    from .submission import write_submission

# Loaded on first use: ``ground_truth`` needs only NumPy and OpenCV (the road-scene generator's worker processes
# import it without torch), the BEV and the metrics need torch.
_MODULES = {
    "INTERPOLATIONS": "bev",
    "KITTI_BEV_GRID": "bev",
    "BevGrid": "bev",
    "BirdsEyeView": "bev",
    "road_to_image_homography": "bev",
    "to_bev": "bev",
    "evaluate_kitti": "evaluate",
    "decode_kitti_gt": "ground_truth",
    "encode_kitti_gt": "ground_truth",
    "find_gt_dir": "ground_truth",
    "kitti_gt_masks": "ground_truth",
    "read_kitti_gt": "ground_truth",
    "KittiRoadMetric": "metric",
    "kitti_road_metrics": "metric",
    "calib_path_for": "results",
    "parse_result_name": "results",
    "read_probability_map": "results",
    "result_files": "results",
    "write_submission": "submission",
}

__all__ = [
    "INTERPOLATIONS",
    "KITTI_BEV_GRID",
    "BevGrid",
    "BirdsEyeView",
    "KittiRoadMetric",
    "calib_path_for",
    "decode_kitti_gt",
    "encode_kitti_gt",
    "evaluate_kitti",
    "find_gt_dir",
    "kitti_gt_masks",
    "kitti_road_metrics",
    "parse_result_name",
    "read_kitti_gt",
    "read_probability_map",
    "result_files",
    "road_to_image_homography",
    "to_bev",
    "write_submission",
]


__getattr__, __dir__ = lazy_names(
    __name__, {name: f"{__name__}.{module}" for name, module in _MODULES.items()}, globals()
)
