"""tcsr's solver: temporally consistent surface reconstruction as a library.

Point-cloud sequences in, metrically-consistent atlases and dense
correspondences out (Bednarik et al., TPAMI / ICCV 2021). Imports nothing from
service/ or worker/.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("tcsr")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
