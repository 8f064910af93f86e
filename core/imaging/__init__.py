"""Images of the body: the numpy rasteriser, the silhouette distance d_S (paper section 6), and the
drawings a user looks at (overlays, plots). Pixel coordinates are (col, row) unless a name says otherwise.
"""

from .raster import NumpyRenderer, project_points, rasterize_mask
from .silhouette import SilhouetteDistanceParams, silhouette_distance

__all__ = ["NumpyRenderer", "project_points", "rasterize_mask", "SilhouetteDistanceParams", "silhouette_distance"]
