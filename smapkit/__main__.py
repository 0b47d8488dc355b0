import sys

from smapkit.cli import main

sys.exit(main())
