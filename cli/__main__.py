"""``python -m prioctl_cli``: the same as the ``prioctl`` console script."""

from .main import main

main()
