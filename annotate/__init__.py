"""Chunking of robot demonstrations into variable-duration action chunks (VLA-4D's dt labels).

* :mod:`annotate.chunking`: the methods, pure numpy (re-exported here);
* :mod:`annotate.dataset`, :mod:`annotate.run`, :mod:`annotate.review`, :mod:`annotate.stats`: reading and
  writing chunked LeRobot datasets, the review tools and statistics (the ``annotate`` CLI,
  :mod:`annotate.cli`);
* :mod:`annotate.executability`: a check in the simulator that held chunk commands retrace the demos.
"""

from annotate.chunking import *  # the pure chunking methods are annotate's public API
from annotate.chunking import __all__  # noqa: F401
