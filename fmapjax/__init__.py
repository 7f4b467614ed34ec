"""fmapjax: deep functional maps for non-rigid shape correspondence, in JAX.

`import fmapjax` is light: submodules load when used (`fmapjax.fmap`, `fmapjax.losses`, ...).
"""

__version__ = "0.1.0"
