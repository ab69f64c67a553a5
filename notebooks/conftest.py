"""``pytest --nbmake notebooks/`` runs the notebooks at the tiny CI size unless LSTS_NB_SIZE says otherwise.

The kernels nbmake starts inherit this process's environment; Jupyter and Colab (no pytest) default to
``full``.
"""

import os

os.environ.setdefault("LSTS_NB_SIZE", "ci")
