import sys

from surveyor.cli import main

# The guard lets worker processes (multiprocessing "spawn") import this module safely.
if __name__ == "__main__":
    sys.exit(main())
