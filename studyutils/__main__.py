import sys

from studyutils.cli import main

sys.exit(main())
