"""Run the command line as ``python -m handctl``."""

from handctl.cli.app import main

if __name__ == "__main__":
    main()
