"""`python -m uwdt …` is the `uwdt` command."""
from ._cli import main

main()
