"""reconstruct: two-eye triangulation through flat ports and the refractor transform."""

from ._dask import triangulate_frame as triangulate_frame
from ._lengths import segment_lengths as segment_lengths
from ._refractor import focal_distances as focal_distances
from ._refractor import refractor as refractor
from ._refractor import refractor_2d as refractor_2d
from ._refractor import refractor_with_mask as refractor_with_mask
from ._refractor_inverse import MAX_INVERSE_REL_ERROR as MAX_INVERSE_REL_ERROR
from ._refractor_inverse import refractor_inverse as refractor_inverse
from ._refractor_inverse import refractor_inverse_error as refractor_inverse_error
from ._refractor_inverse import refractor_inverse_with_mask as refractor_inverse_with_mask
from ._sharding import point_mesh as point_mesh
from ._sharding import replicate as replicate
from ._sharding import shard_rows as shard_rows
from ._triangulate import CHUNK as CHUNK
from ._triangulate import METHODS as METHODS
from ._triangulate import Triangulation as Triangulation
from ._triangulate import common_normal as common_normal
from ._triangulate import padded_size as padded_size
from ._triangulate import triangulate as triangulate
from ._triangulate import triangulation_covariance as triangulation_covariance
