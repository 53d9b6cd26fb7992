import sys

from swiftdiff.cli import main

sys.exit(main())
