"""What is trained and what it controls: the torch networks V and pi (``models.build``), the closed
loops in torch (the platoon, an own linear plant), the closed-form linear starts, and networks <->
``lyapcert/v1`` certificates.

Modules: ``dynamics``, ``export``, ``linear_init``, ``linear_plant``, ``models``, ``soft_core_init``.
"""
