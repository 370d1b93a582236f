import sys

from fedv2g.cli import main

sys.exit(main())
