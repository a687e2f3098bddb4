"""memcosim's shared layer and its console command.

Below every other package: :mod:`memcosim.cli` (argument types, one-line errors, thread
limits of the command-line tools) and :mod:`memcosim.outputs` (output folders and atomic
writes), which :mod:`accel`, :mod:`nav`, :mod:`cosim`, :mod:`reports` and :mod:`fmu` use and
which import none of them. :mod:`memcosim.commands` is the ``memcosim SUBCOMMAND`` console
command; it runs the tools by module name and imports none of them either.
"""
