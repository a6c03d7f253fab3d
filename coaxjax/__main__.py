"""`python -m coaxjax` is the `coaxjax` console script."""

from coaxjax.cli import console_main

console_main()
