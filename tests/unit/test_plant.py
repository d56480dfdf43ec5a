import numpy as np
import pytest

from controllers import BeamGeometry, PlantModel
from controllers.plant import eq2_matrix_rad


def test_eq2_in_si_units_matches_the_documented_gains() -> None:
    g = eq2_matrix_rad(BeamGeometry())
    np.testing.assert_allclose(g, [[0.2285, 0.2285], [0.1067, -0.1067]], atol=5e-5)
    assert np.linalg.cond(g) == pytest.approx(2.14, abs=0.005)


def test_degrees_per_unit_and_row_order() -> None:
    lab = PlantModel(axes="lab").gain_matrix()
    paper = PlantModel(axes="paper").gain_matrix()
    # On the limb yaw follows u1 + u2: the [1, 1] row is first.
    np.testing.assert_allclose(lab, [[13.09, 13.09], [6.11, -6.11]], atol=0.01)
    np.testing.assert_allclose(paper, lab[::-1])


def test_lab_millimetre_convention_is_a_thousand_times_larger() -> None:
    np.testing.assert_allclose(
        PlantModel(units="lab-mm").gain_matrix(), 1000 * PlantModel(units="si").gain_matrix()
    )


def test_identified_matrix_is_used_as_given_and_recorded() -> None:
    model = PlantModel(units="identified", matrix_deg=((50.0, 40.0), (60.0, -70.0)))
    np.testing.assert_array_equal(model.gain_matrix(), [[50, 40], [60, -70]])
    assert model.describe()["matrix_deg_per_unit"] == [[50, 40], [60, -70]]
    with pytest.raises(ValueError, match="singular"):
        PlantModel(units="identified", matrix_deg=((1.0, 1.0), (1.0, 1.0))).gain_matrix()


def test_unknown_units_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown plant units"):
        PlantModel(units="furlongs")  # type: ignore[arg-type]
