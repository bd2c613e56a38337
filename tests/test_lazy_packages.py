"""Packages that load their names on first use (sne_kornia, normals, kitti, io, through sne_kornia._lazy): every
exported name resolves to the object of its module, submodules are reachable as attributes, and an unknown name is
an AttributeError that names the package."""

from __future__ import annotations

import importlib
import operator

import pytest

PACKAGES = ("sne_kornia", "sne_kornia.normals", "sne_kornia.kitti", "sne_kornia.io")


@pytest.mark.parametrize("package", PACKAGES)
def test_every_exported_name_resolves(package):
    mod = importlib.import_module(package)
    for name in mod.__all__:
        value = getattr(mod, name)
        assert value is not None, name
        assert name in dir(mod)


@pytest.mark.parametrize(
    ("package", "name", "module"),
    [
        ("sne_kornia.normals", "SNE", "sne_kornia.normals.estimate"),
        ("sne_kornia.normals", "KERNELS", "sne_kornia.normals.kernels"),
        ("sne_kornia.kitti", "encode_kitti_gt", "sne_kornia.kitti.ground_truth"),
        ("sne_kornia.kitti", "BirdsEyeView", "sne_kornia.kitti.bev"),
        ("sne_kornia.io", "to_tensor_depth", "sne_kornia.io.tensors"),
    ],
)
def test_a_name_is_its_modules_object(package, name, module):
    assert getattr(importlib.import_module(package), name) is getattr(importlib.import_module(module), name)


def test_submodules_are_attributes():
    import sne_kornia.kitti
    import sne_kornia.normals

    assert sne_kornia.normals.scenes is importlib.import_module("sne_kornia.normals.scenes")
    assert sne_kornia.kitti.submission is importlib.import_module("sne_kornia.kitti.submission")


@pytest.mark.parametrize("package", PACKAGES)
def test_unknown_name_is_an_attribute_error(package):
    with pytest.raises(AttributeError, match=f"module '{package}' has no attribute 'no_such_name'"):
        operator.attrgetter("no_such_name")(importlib.import_module(package))


def test_metrics_keeps_the_ignore_index():
    from sne_kornia.labels import IGNORE_INDEX
    from sne_kornia.metrics import IGNORE_INDEX as from_metrics

    assert from_metrics == IGNORE_INDEX == 255
