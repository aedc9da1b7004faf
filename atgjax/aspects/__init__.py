"""Aspects (ICRA'17 §III-B, Humanoids'18 §III-A3/4): descriptors r, q, l (+ force, proprioception),
the generalized-Gaussian likelihood over a fixed-capacity `AspectBank` (one production form per backend,
`likelihood.IMPLS`; shared terms in `likelihood_terms`), posterior and MAP aspect."""

from atgjax.aspects.aspect import DEFAULT_LOCATION_FRAMES, Aspect, Descriptors, decode_keys, describe, encode_keys, level_from_ids
from atgjax.aspects.bank import AspectBank
from atgjax.aspects.likelihood import (
    BankForm,
    LikelihoodParams,
    aspect_similarity,
    ggd_log_partition,
    ggd_logpdf,
    log_likelihood,
    similarity_matrix,
)
from atgjax.aspects.posterior import log_posterior, map_aspect

__all__ = [
    "DEFAULT_LOCATION_FRAMES",
    "Aspect",
    "AspectBank",
    "BankForm",
    "Descriptors",
    "LikelihoodParams",
    "aspect_similarity",
    "decode_keys",
    "describe",
    "encode_keys",
    "ggd_log_partition",
    "ggd_logpdf",
    "level_from_ids",
    "log_likelihood",
    "log_posterior",
    "map_aspect",
    "similarity_matrix",
]
