"""Jinja2 templates of the reproduction report (:mod:`lbmpc.quadrotor.report`): Markdown and HTML."""
