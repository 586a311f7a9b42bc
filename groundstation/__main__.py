"""`python -m groundstation` is `taipan-gcs`."""
import sys

from groundstation.cli import main

sys.exit(main())
