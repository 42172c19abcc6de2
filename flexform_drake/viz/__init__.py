"""Pictures of a formation, all drawn through one convention (``geometry``).

- ``geometry``          arm polylines, the desired-shape fit (SO(2), eq. (14)), W_i outlines, kind labels
- ``figures``           the paper's Figs. 5-7 and U(t) from a SimulationResult (matplotlib, resampled)
- ``drawing``           one picture of a formation: bases, arms, edges, fitted x* (``flexform draw``)
- ``reachable_figure``  Fig. 2: x̂_1 of the solutions of S_W
- ``certified_figure``  Fig. 2 with the certified boxes of ``analysis.certify`` drawn over it
- ``visualizer``        FormationVisualizer, a Drake system drawing the formation in Meshcat live
- ``animation``         the HTML recording of a run, built on FormationVisualizer
- ``graphviz``          Graphviz views of the diagram: formation view (default) and Drake's full view
- ``formation_view``    the formation view's layout and text
"""
