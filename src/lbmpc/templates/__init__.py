"""Jinja2 templates of the reproduction report (:mod:`lbmpc.report`): Markdown and HTML."""
