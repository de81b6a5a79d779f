"""Common code shared by every ispace-nav process: errors, geometry, map formats.

Everything in this package is pure: no sockets, no asyncio, no files.
"""
