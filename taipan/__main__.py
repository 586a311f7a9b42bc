import sys

from taipan.cli import main

sys.exit(main())
