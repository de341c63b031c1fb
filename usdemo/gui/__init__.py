"""The desktop app: one window, three tabs (Acquire, Annotate, Model).

The only package that imports PySide6 and pyqtgraph (docs/architecture.md). Each tab is
a thin view over Qt-free core objects; :mod:`usdemo.acquire.session` and
:mod:`usdemo.acquire.health` hold the Acquire tab's state and rules without Qt.
"""
