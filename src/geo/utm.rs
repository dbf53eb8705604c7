//! UTM ↔ WGS84 for any zone and hemisphere: the Krüger series to sixth order in the third
//! flattening n (Karney, "Transverse Mercator with an accuracy of a few nanometers", J. Geodesy
//! 85 (2011), eqs. 35–36), which is accurate to well under a millimetre within a zone (and a few
//! millimetres 3000 km from the central meridian). The inverse solves the conformal-latitude
//! equation by Newton's method (Karney eq. 19–21).
//!
//! Horizontal position errors are reported as the Euclidean UTM distance ([`utm_distance`]);
//! the authors' equirectangular approximation ([`equirectangular_error_m`]) is kept for
//! comparison with their published numbers.

use super::error::{GeoError, GeoResult};

/// WGS84 semi-major axis, metres.
pub const WGS84_A: f64 = 6_378_137.0;
/// WGS84 flattening.
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
/// UTM central scale factor.
pub const UTM_K0: f64 = 0.9996;
/// UTM false easting, metres.
pub const UTM_FALSE_EASTING: f64 = 500_000.0;
/// UTM false northing of the southern hemisphere, metres.
pub const UTM_FALSE_NORTHING_SOUTH: f64 = 10_000_000.0;
/// Metres per degree of latitude in the authors' error formula (their `calculate_6dof_errors`).
pub const AUTHORS_METRES_PER_DEGREE: f64 = 111_320.0;

/// A UTM zone: number 1..=60 and hemisphere.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct UtmZone {
    /// Zone number, 1..=60.
    pub zone: u8,
    /// Northern hemisphere (false northing 0) or southern (10 000 km).
    pub north: bool,
}

impl UtmZone {
    /// Zone from its number and hemisphere; errors outside 1..=60.
    pub fn new(zone: u8, north: bool) -> GeoResult<Self> {
        if !(1..=60).contains(&zone) {
            return Err(GeoError::bad("UTM zone", "zone", "1..=60", zone));
        }
        Ok(Self { zone, north })
    }

    /// Parses the region file's `UTM_SYSTEM` (`49N`, `33S`, `49n`, `49`, `49 N`). A bare number
    /// means north. Latitude-band letters (C..X, as in `49R`) are accepted too: bands N..X are
    /// north, C..M south.
    pub fn parse(s: &str) -> GeoResult<Self> {
        let t: String = s.trim().chars().filter(|c| !c.is_whitespace()).collect();
        let digits: String = t.chars().take_while(|c| c.is_ascii_digit()).collect();
        let rest = t[digits.len()..].to_ascii_uppercase();
        let bad = || GeoError::bad("UTM_SYSTEM", "UTM_SYSTEM", "a zone like 49N or 33S", format!("{s:?}"));
        let zone: u8 = digits.parse().map_err(|_| bad())?;
        let north = match rest.as_str() {
            "" | "N" | "NORTH" => true,
            "S" | "SOUTH" => false,
            b if b.len() == 1 => {
                let c = b.as_bytes()[0];
                match c {
                    b'N'..=b'X' if c != b'O' => true,
                    b'C'..=b'M' if c != b'I' => false,
                    _ => return Err(bad()),
                }
            }
            _ => return Err(bad()),
        };
        Self::new(zone, north).map_err(|_| bad())
    }

    /// The zone from an EPSG code of WGS84 / UTM: 326zz north, 327zz south.
    pub fn from_epsg(code: u32) -> GeoResult<Self> {
        let (north, z) = match code {
            32601..=32660 => (true, code - 32600),
            32701..=32760 => (false, code - 32700),
            _ => return Err(GeoError::bad("GeoTIFF", "ProjectedCSTypeGeoKey", "an EPSG code 32601..32660 or 32701..32760 (WGS84 / UTM)", code)),
        };
        Self::new(z as u8, north)
    }

    /// EPSG code of this zone (326zz / 327zz).
    pub fn epsg(&self) -> u32 {
        (if self.north { 32600 } else { 32700 }) + self.zone as u32
    }

    /// The standard zone of a position (6° zones, with the Norway and Svalbard exceptions).
    pub fn for_position(lat_deg: f64, lon_deg: f64) -> Self {
        let lon = (lon_deg + 180.0).rem_euclid(360.0) - 180.0;
        let mut z = (((lon + 180.0) / 6.0).floor() as i32 + 1).clamp(1, 60);
        if (56.0..64.0).contains(&lat_deg) && (3.0..12.0).contains(&lon) {
            z = 32;
        }
        if (72.0..84.0).contains(&lat_deg) && (0.0..42.0).contains(&lon) {
            z = if lon < 9.0 {
                31
            } else if lon < 21.0 {
                33
            } else if lon < 33.0 {
                35
            } else {
                37
            };
        }
        Self { zone: z as u8, north: lat_deg >= 0.0 }
    }

    /// Central meridian, degrees.
    pub fn central_meridian_deg(&self) -> f64 {
        self.zone as f64 * 6.0 - 183.0
    }

    fn false_northing(&self) -> f64 {
        if self.north {
            0.0
        } else {
            UTM_FALSE_NORTHING_SOUTH
        }
    }
}

impl std::fmt::Display for UtmZone {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}{}", self.zone, if self.north { 'N' } else { 'S' })
    }
}

/// Series constants of the WGS84 ellipsoid (Karney 2011 eqs. 14, 35, 36).
struct Series {
    e: f64,
    a_rect: f64,
    alpha: [f64; 6],
    beta: [f64; 6],
}

fn series() -> &'static Series {
    static S: std::sync::OnceLock<Series> = std::sync::OnceLock::new();
    S.get_or_init(|| {
        let f = WGS84_F;
        let n = f / (2.0 - f);
        let (n2, n3, n4, n5, n6) = (n * n, n * n * n, n.powi(4), n.powi(5), n.powi(6));
        let e = (f * (2.0 - f)).sqrt();
        let a_rect = WGS84_A / (1.0 + n) * (1.0 + n2 / 4.0 + n4 / 64.0 + n6 / 256.0);
        let alpha = [
            n / 2.0 - 2.0 / 3.0 * n2 + 5.0 / 16.0 * n3 + 41.0 / 180.0 * n4 - 127.0 / 288.0 * n5 + 7891.0 / 37800.0 * n6,
            13.0 / 48.0 * n2 - 3.0 / 5.0 * n3 + 557.0 / 1440.0 * n4 + 281.0 / 630.0 * n5 - 1983433.0 / 1935360.0 * n6,
            61.0 / 240.0 * n3 - 103.0 / 140.0 * n4 + 15061.0 / 26880.0 * n5 + 167603.0 / 181440.0 * n6,
            49561.0 / 161280.0 * n4 - 179.0 / 168.0 * n5 + 6601661.0 / 7257600.0 * n6,
            34729.0 / 80640.0 * n5 - 3418889.0 / 1995840.0 * n6,
            212378941.0 / 319334400.0 * n6,
        ];
        let beta = [
            n / 2.0 - 2.0 / 3.0 * n2 + 37.0 / 96.0 * n3 - 1.0 / 360.0 * n4 - 81.0 / 512.0 * n5 + 96199.0 / 604800.0 * n6,
            1.0 / 48.0 * n2 + 1.0 / 15.0 * n3 - 437.0 / 1440.0 * n4 + 46.0 / 105.0 * n5 - 1118711.0 / 3870720.0 * n6,
            17.0 / 480.0 * n3 - 37.0 / 840.0 * n4 - 209.0 / 4480.0 * n5 + 5569.0 / 90720.0 * n6,
            4397.0 / 161280.0 * n4 - 11.0 / 504.0 * n5 - 830251.0 / 7257600.0 * n6,
            4583.0 / 161280.0 * n5 - 108847.0 / 3991680.0 * n6,
            20648693.0 / 638668800.0 * n6,
        ];
        Series { e, a_rect, alpha, beta }
    })
}

/// WGS84 latitude/longitude (degrees) to UTM easting/northing (metres) in `zone` (which need
/// not be the position's standard zone: the series stays accurate several degrees outside).
pub fn wgs84_to_utm(lat_deg: f64, lon_deg: f64, zone: UtmZone) -> (f64, f64) {
    let s = series();
    let phi = lat_deg.to_radians();
    let lam = ((lon_deg - zone.central_meridian_deg() + 180.0).rem_euclid(360.0) - 180.0).to_radians();
    // Conformal latitude via tau' (Karney eq. 7–9), written with sinh/atanh to stay exact near
    // the equator.
    let tau = phi.tan();
    let sigma = (s.e * (s.e * tau / (1.0 + tau * tau).sqrt()).atanh()).sinh();
    let tau_p = tau * (1.0 + sigma * sigma).sqrt() - sigma * (1.0 + tau * tau).sqrt();
    let xi_p = tau_p.atan2(lam.cos());
    let eta_p = (lam.sin() / (tau_p * tau_p + lam.cos() * lam.cos()).sqrt()).asinh();
    let mut xi = xi_p;
    let mut eta = eta_p;
    for (j, a) in s.alpha.iter().enumerate() {
        let k = 2.0 * (j as f64 + 1.0);
        xi += a * (k * xi_p).sin() * (k * eta_p).cosh();
        eta += a * (k * xi_p).cos() * (k * eta_p).sinh();
    }
    let e = UTM_FALSE_EASTING + UTM_K0 * s.a_rect * eta;
    let n = zone.false_northing() + UTM_K0 * s.a_rect * xi;
    (e, n)
}

/// UTM easting/northing (metres) in `zone` to WGS84 latitude/longitude (degrees).
pub fn utm_to_wgs84(easting: f64, northing: f64, zone: UtmZone) -> (f64, f64) {
    let s = series();
    let xi = (northing - zone.false_northing()) / (UTM_K0 * s.a_rect);
    let eta = (easting - UTM_FALSE_EASTING) / (UTM_K0 * s.a_rect);
    let mut xi_p = xi;
    let mut eta_p = eta;
    for (j, b) in s.beta.iter().enumerate() {
        let k = 2.0 * (j as f64 + 1.0);
        xi_p -= b * (k * xi).sin() * (k * eta).cosh();
        eta_p -= b * (k * xi).cos() * (k * eta).sinh();
    }
    let sinh_eta = eta_p.sinh();
    let sin_xi = xi_p.sin();
    let cos_xi = xi_p.cos();
    let tau_p = sin_xi / (sinh_eta * sinh_eta + cos_xi * cos_xi).sqrt();
    let lam = sinh_eta.atan2(cos_xi);
    // Newton on tau (Karney eq. 19–21); converges to machine precision in 2–3 steps.
    let e2 = s.e * s.e;
    let mut tau = tau_p;
    for _ in 0..8 {
        let sigma = (s.e * (s.e * tau / (1.0 + tau * tau).sqrt()).atanh()).sinh();
        let tau_i = tau * (1.0 + sigma * sigma).sqrt() - sigma * (1.0 + tau * tau).sqrt();
        let d = (tau_p - tau_i) / (1.0 + tau_i * tau_i).sqrt() * (1.0 + (1.0 - e2) * tau * tau) / ((1.0 - e2) * (1.0 + tau * tau).sqrt());
        tau += d;
        if d.abs() < 1e-14 {
            break;
        }
    }
    let lat = tau.atan().to_degrees();
    let lon = (lam.to_degrees() + zone.central_meridian_deg() + 180.0).rem_euclid(360.0) - 180.0;
    (lat, lon)
}

/// Horizontal distance between two UTM positions of the same zone, metres: the project's error
/// metric.
pub fn utm_distance(a: (f64, f64), b: (f64, f64)) -> f64 {
    (a.0 - b.0).hypot(a.1 - b.1)
}

/// The authors' equirectangular horizontal error (their `calculate_6dof_errors`), metres:
/// `Δlat·111320` and `Δlon·111320·cos(lat_true)`, combined by Pythagoras. Kept only to compare
/// with their numbers; it differs from [`utm_distance`] by the UTM scale factor (≤ 0.1 %) and by
/// the spherical approximation (up to ~0.5 %).
pub fn equirectangular_error_m(lat_true: f64, lon_true: f64, lat_est: f64, lon_est: f64) -> f64 {
    let dn = (lat_est - lat_true) * AUTHORS_METRES_PER_DEGREE;
    let de = (lon_est - lon_true) * AUTHORS_METRES_PER_DEGREE * lat_true.to_radians().cos();
    dn.hypot(de)
}
