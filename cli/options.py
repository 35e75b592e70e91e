"""Options shared by several commands."""

import click

ee_option = click.option("--ee", multiple=True, metavar="LINK",
                         help="End-effector link (repeat for several). Default: the robot's own, "
                              "or the URDF's single leaf link.")
base_option = click.option("--base", metavar="LINK", default=None,
                           help="Base link poses are expressed in. Default: the root link.")
