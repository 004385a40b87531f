"""``clip-state label``: a local web page to label a bag's states and review recognizers.

ROS-free, standard library ``http.server`` only; the page is static HTML, CSS and JavaScript
shipped in ``static/`` (no build step, nothing fetched from elsewhere). It sits at the top of
the layering beside ``cli``: it imports ``usecases``, ``bags`` and ``core`` through
:mod:`.sources`, and only ``cli`` imports it.
"""
