"""Vehicle-to-infrastructure cooperation: roadside units (``units``), what they send
(``payload``), the link that carries it (``channel``), its move into the ego frame (``fusion``)
and the per-episode link that ties them to the observation builder (``link``).

Spec: ``../shared/spec/v2x.md``. Data still flows one way: the unit renders from the world
state, the channel delays or drops, the ego receives what arrived; nothing feeds back.
"""
