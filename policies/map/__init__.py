"""MAP (Map-Assisted Planning) in torch: network, losses, training and the policy wrapper.

torch is imported only inside this package; map_sim reaches it through entry points.
"""
