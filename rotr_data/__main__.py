"""``python -m rotr_data`` is ``rotr-data``."""

from rotr_data.cli import main

main()
