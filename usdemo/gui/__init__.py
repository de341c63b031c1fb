"""The desktop app: one window, three tabs (Acquire, Annotate, Model).

The only package that imports PySide6 and pyqtgraph (docs/architecture.md). Each tab is
a thin view over Qt-free core objects: the Acquire tab over
:class:`usdemo.acquire.session.RigSession`, the Annotate tab over
:class:`usdemo.annotate.workspace.AnnotationWorkspace`; :mod:`usdemo.gui.worker` runs
any job (usdemo.jobs) off the GUI thread.
"""
