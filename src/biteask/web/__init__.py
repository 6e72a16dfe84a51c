"""The person's web page for a live session (``biteask serve``, the ``[live]`` extra).

The page shows one question per screen, works by keyboard, switch scanning
and pointer, speaks if asked, and shows STOP during every robot motion; a
separate researcher's view shows the decisions. The server runs every
session of its folder in one event loop; each session is the live engine of
:mod:`biteask.live.session` with a :class:`~biteask.web.front.WebFrontEnd`.
"""
