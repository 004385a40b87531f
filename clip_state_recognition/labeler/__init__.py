"""``clip-state label``: a local web page to label a bag's states and review recognizers
(standard library ``http.server``; the page is static files in ``static/``, no build step)."""
