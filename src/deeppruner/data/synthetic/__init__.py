"""Synthetic stereo pairs with exact disparity and occlusion ground truth.

Versions (``SyntheticConfig.version``)
---------------------------------------
* ``version=2`` (the default, for new training): an indoor-like room.  A back wall (fronto-
  parallel or slanted) with an optional floor and side wall meeting it along exact creases; an
  optional table (slanted top on thin legs standing on the floor) and boxes standing on the
  floor; free objects (ellipses, rectangles, superellipses, blobs; planar or curved), half of
  them placed in front of an earlier object so that occlusion boundaries also fall inside
  foreground regions; thin poles, cables and rails 1-7 px wide (``extra["thin"]``).  Textures:
  photographs (``texture_sources``, ``texture_dirs``, see :mod:`deeppruner.data.textures`),
  multi-octave noise, repeated patterns (stripes, checkerboards, grids, tiles) and, on walls,
  floors and table tops, weak smooth low-contrast paint (``extra["low_texture"]``).  The
  disparity follows indoor scenes at quarter/half resolution: at 512 px width (max_disp 128)
  about 99 % of pixels lie in 10-120 px, the wall mostly at 8-32 px, near objects up
  to 128 px.
  Every pair is a pure function of ``(seed, config)``: geometry (room, furniture, objects, thin
  structures), each surface's texture, each view's exposure and each view's degradations draw
  from separate streams ``SeedSequence(seed, spawn_key=(concern, part, ...))``, so a texture
  choice or a switched-off feature never shifts the geometry or any other feature.
* ``version=1``: the original generator - a slanted background plus ``min_objects`` to
  ``max_objects`` textured objects, one random stream for everything.  It reproduces the data
  generated before versions existed bit for bit (tested).  Its photo textures are matplotlib's
  sample photographs; when they were missing it used to fall back silently to other data
  (ground truth shifted by up to 28.8 px for seed 0), so now ``photo_textures=True`` without
  matplotlib raises a one-line :class:`DeepPrunerInputError`; ``photo_textures=False``
  reproduces what it generated without matplotlib.

The README's held-out numbers (EPE 1.10 px / D1 3.8 % for the default of 2026-12-25 with its plane stage,
55.18 px / 97.5 % untrained) are on **version 1**: the held-out set is
``SyntheticStereo(count=20, size=(256, 512), seed=0, version=1)`` (matplotlib installed, as in
the test environment; had it been missing, add ``photo_textures=False``), reachable as
``open_dataset("synthetic", count=20, version=1)`` and scored by ``deeppruner evaluate --dataset
synthetic --count 20 --size 256 512`` (``--synthetic-version 2`` for the version-2 set; the
shipped networks trained on both versions).  The shipped demo pair is version 1 too.

Scene model
-----------
Every surface ``s`` is described in *left-image coordinates*: a support shape (ellipse,
rotated rectangle, superellipse or a smooth blob; none for the background) and a disparity
function ``d_s(x, y)`` - a slanted plane, plus for curved objects a Gaussian bump.  Textures are
painted on each surface in left coordinates.

Rendering (exact in the sense ``left(x) == right(x - d(x))``)
--------------------------------------------------------------
* Left view: a z-buffer over the surfaces covering each pixel; the largest disparity (nearest
  surface) wins.  Colours are the texture at integer positions.
* Right view: for every right pixel ``xr`` and surface ``s`` the source point is the solution
  ``x`` of ``x - d_s(x, y) = xr`` (closed form for planes; Newton iterations for curved
  surfaces, whose slant is kept below 0.5 so the mapping is monotonic and Newton converges to
  float precision).  The nearest surface whose support contains ``x`` wins and the texture is
  sampled at ``x`` (linear interpolation along the row).
* Occlusion: a left pixel with disparity ``d`` on surface ``s`` is occluded when, at its
  right-view position ``x - d``, the nearest surface is another one, or when ``x - d`` falls
  outside the right image.  The ground truth disparity is dense and exact everywhere;
  ``extra["occluded"]`` marks occluded pixels and ``extra["noc"]`` the rest.

Image-level changes after rendering
-----------------------------------
They alter the images only, never the ground truth, which stays the exact horizontal
disparity of the rendered scene.  ``photometric=True``: per-view, per-channel gain and bias and
Gaussian noise (version 2 adds per-view gamma, vignetting and signal-dependent shot noise).
Version 2 also blurs each view with its own Gaussian sigma in ``[0, blur_sigma]`` (slight
defocus) and resamples the right view at rows ``y + dy``, ``|dy| <= vertical_shift`` (a
sub-pixel vertical misalignment; ``extra["vertical_shift"]`` is ``dy``), both before the
exposure changes.  ``SyntheticConfig().clean()`` switches all of them off.
"""

from .config import LATEST_VERSION, SyntheticConfig, check_options, parse_options
from .generate import SyntheticStereo, generate_pair, write_sceneflow_layout
from .v1 import texture_photos

__all__ = ["LATEST_VERSION", "SyntheticConfig", "check_options", "parse_options", "generate_pair", "SyntheticStereo",
           "write_sceneflow_layout", "texture_photos"]
