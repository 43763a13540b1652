"""reconstruct: two-eye triangulation through flat ports and the refractor transform."""

from ._lengths import segment_lengths as segment_lengths
from ._refractor import refractor as refractor
from ._refractor import refractor_inverse as refractor_inverse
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
