"""Reusable Flax (linen) layers, one concept per module.

- ``conv2d``: GroupNorm/SiLU residual blocks, a 2D encoder and a 2D decoder (hourglass / U-Net pieces).
- ``attention``: pre-LayerNorm cross- and self-attention layers with an MLP.
- ``perceiver``: Perceiver fusion of a token set with conditioning tokens.
- ``transformer``: a stack of self-attention layers.
- ``positional``: fixed sinusoidal encodings (1D, 2D).
- ``mlp``: a plain multi-layer perceptron.
- ``sampling``: bilinear sampling of (H, W, C) maps at continuous pixel coordinates.
- ``roi_align``: RoI-align (bilinear) of a feature map at a box.
- ``unet1d``, ``unet3d``, ``vit``: the fine model's layers.
- ``group_norm``: flax's GroupNorm with a closed-form derivative (fewer reductions when differentiated).

Pixel convention everywhere (as ``vidbot_jax.geometry``): ``(u, v)`` = (column, row), the centre of pixel
``[i, j]`` at ``(j, i)``; an image of width W spans ``u`` in ``[-0.5, W - 0.5]``.
"""
