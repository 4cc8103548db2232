"""The rclpy nodes of Osiris: one thin module per node over the ROS-free stages.

Importing this package (every node entry point and the composed process do, before numpy loads)
makes OpenBLAS single-threaded unless the environment says otherwise: the nodes' matrix products are
small, and on a 2-core robot computer shared by seven processes an idle BLAS worker thread spins
(measured: the reasoning's cold pass at 1,816 plants 3.9-4.4 CPU-s with one thread, 5.1-5.6 with two,
same wall time). OpenCV and onnxruntime keep their own thread settings (the nodes' ``threads``).
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
