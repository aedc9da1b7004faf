"""Vision: the AlexNet port (Flax/JAX), weight loaders, preprocessing, the masked forward pass.

`conv_activations` etc. are the functional core; `AlexNet` is the Flax linen module over it (same params).

Engineer B's hierarchical-features names are re-exported below the AlexNet block.
"""

from atgjax.vision.alexnet import (
    ARCH_SPECS,
    AlexNet,
    ARCHS,
    CONV_LAYERS,
    arch_spec,
    conv_activations,
    conv_layer,
    fc_features,
    init_params,
    lrn,
    max_pool,
    pool5,
    resize_mask,
)
from atgjax.vision.features_types import HierarchicalFeatures
from atgjax.vision.preprocess import preprocess
from atgjax.vision.weights import (
    WeightsError,
    check_params,
    load_caffenet,
    load_params,
    load_torchvision_alexnet,
    params_sha256,
    resolve_weights,
    save_params,
)

__all__ = [
    "ARCH_SPECS",
    "AlexNet",
    "ARCHS",
    "CONV_LAYERS",
    "HierarchicalFeatures",
    "WeightsError",
    "arch_spec",
    "check_params",
    "conv_activations",
    "conv_layer",
    "fc_features",
    "init_params",
    "load_caffenet",
    "load_params",
    "load_torchvision_alexnet",
    "lrn",
    "max_pool",
    "params_sha256",
    "pool5",
    "preprocess",
    "resize_mask",
    "resolve_weights",
    "save_params",
]

# --- hierarchical features (engineer B) ---
from atgjax.vision.guided import guided_backprop_window, guided_relu, layer_window_vjp  # noqa: E402
from atgjax.vision.hierarchical import hierarchical_features, num_features  # noqa: E402

__all__ += ["guided_backprop_window", "guided_relu", "hierarchical_features", "layer_window_vjp", "num_features"]
from atgjax.vision.hierarchical import guided_map, layer_masks, masked_activations, receptive_field_grid  # noqa: E402

__all__ += ["guided_map", "layer_masks", "masked_activations", "receptive_field_grid"]
