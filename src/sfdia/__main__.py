import sys

from sfdia.cli import main

if __name__ == "__main__":  # `python -m sfdia`; importing the module runs nothing
    sys.exit(main())
