"""``python -m shoal``: the ``shoal`` command (:func:`shoal.cli.main`), for an environment
whose scripts folder is not on the PATH."""

from shoal.cli import main

if __name__ == "__main__":
    main()
