"""Layers of single networks that are operators in their own right (each with its own tests).

- :mod:`~zoo.nets.layers.gated_conv`: the gated convolutional layer (GCL) of GSCNN's shape stream.
- :mod:`~zoo.nets.layers.canny`: Canny edges of a network input through OpenCV (GSCNN's image gradient).
- :mod:`~zoo.nets.layers.dupsample`: data-dependent upsampling with a reconstruction matrix fitted to labels.
- :mod:`~zoo.nets.layers.aspp`: ASPP branches and the DeepLabv3+ decoder's refining convs (DeepLabv3+, GSCNN,
  DUpsampling).

The small conv-BN-ReLU helpers every network uses are in :mod:`zoo.nets._layers`.
"""
