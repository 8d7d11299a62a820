"""The operations that grow worlds: a spawn, a grow, fusion, placing known panoramas, the live preview, new worlds (pure Python)."""
