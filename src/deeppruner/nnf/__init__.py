"""Differentiable PatchMatch as a library: nearest-neighbour fields between any two images.

``differentiable`` (:func:`~deeppruner.nnf.differentiable.patch_match_2d`, built on the
network's PatchMatch primitives) and ``classic`` (Barnes et al. 2009, the reference).

May import: ``network``, ``io``, ``errors``.
"""
