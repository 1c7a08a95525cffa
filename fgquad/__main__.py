import sys

from fgquad.cli import main

sys.exit(main())
