"""What a reader gets: Markdown reports (markdown.py) and matplotlib figures (figures.py,
recognition_figures.py).
"""
