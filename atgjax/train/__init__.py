"""Training the CNN where it measurably helps: view-consistent AlexNet features from procedural renders.

    atgjax train configs/train_view_consistent.yaml [--set k=v] [--out DIR]

`data` (device-side view pairs with exact correspondences), `losses` (dense InfoNCE + rank consistency +
variance hinge), `checkpoint` (atomic, pickle-free), `loop` (the resumable run), `evaluate` (repeatability of the
traced features on held-out scenes). See docs/training.md.
"""

from atgjax.train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from atgjax.train.data import PairBatch, PairConfig, PairSampler
from atgjax.train.losses import LossConfig, pair_batch_loss
from atgjax.train.loop import default_config, fingerprint, resolve_config, train

__all__ = ["CheckpointError", "LossConfig", "PairBatch", "PairConfig", "PairSampler", "default_config",
           "fingerprint", "load_checkpoint", "pair_batch_loss", "resolve_config", "save_checkpoint", "train"]
