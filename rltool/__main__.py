"""``python -m rltool``: the same command line as the ``rltool`` script."""

from rltool.cli.main import main

if __name__ == "__main__":
    main()
