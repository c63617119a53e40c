"""`python -m rkbcal.cli`."""

from . import main

main()
