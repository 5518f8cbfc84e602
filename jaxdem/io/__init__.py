"""Output writers: VTK for ParaView (`vtk.py`)."""
