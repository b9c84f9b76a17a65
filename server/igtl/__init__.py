"""OpenIGTLink server of the console (``oitrack serve --igtl-port PORT``): see :mod:`server.igtl.server`."""
