"""`python -m teamgail` runs the command-line tool, as the `teamgail` script does."""

from teamgail.cli import main

if __name__ == "__main__":
    main()
