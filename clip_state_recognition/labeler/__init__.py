"""``clip-state label``: a local web page to label a bag's states and review recognizers.

ROS-free, standard library ``http.server`` only; the page is static HTML, CSS and JavaScript
shipped in ``static/`` (no build step, nothing fetched from elsewhere). What it takes from
the rest of the package goes through :mod:`.sources`.
"""
