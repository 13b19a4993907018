import sys

from surveyor.cli import main

sys.exit(main())
