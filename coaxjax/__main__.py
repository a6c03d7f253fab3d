"""`python -m coaxjax` is the `coaxjax` console script."""

import sys

from coaxjax.cli import main

sys.exit(main())
