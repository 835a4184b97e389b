//! The ASF and AMC parsers: plain Rust over glam, no ECS.

use core::fmt;

use glam::{EulerRot, Quat, Vec3};

/// A parse error: the line it was found on (1-based; 0 when it concerns the file as a whole) and
/// what was expected.
///
/// Displays as `line 42: expected 3 values after `limits`, found 2`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AsfError {
    /// 1-based line number, or 0 for a problem with the whole file (a missing section, a cycle).
    pub line: usize,
    /// What was wrong, in words.
    pub message: String,
}

impl AsfError {
    pub(super) fn new(line: usize, message: impl Into<String>) -> Self {
        Self { line, message: message.into() }
    }
}

impl fmt::Display for AsfError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line == 0 {
            write!(f, "{}", self.message)
        } else {
            write!(f, "line {}: {}", self.line, self.message)
        }
    }
}

impl std::error::Error for AsfError {}

/// Unit of the angles in a file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum AngleUnit {
    /// Degrees (`angle deg`, `:DEGREES`): what the CMU files use.
    #[default]
    Degrees,
    /// Radians (`angle rad`, `:RADIANS`).
    Radians,
}

impl AngleUnit {
    fn to_radians(self, value: f32) -> f32 {
        match self {
            Self::Degrees => value.to_radians(),
            Self::Radians => value,
        }
    }
}

/// The `:units` section.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AsfUnits {
    /// `mass`: a multiplier for masses (kept, unused by IK).
    pub mass: f32,
    /// `length`: the file's lengths are inches times this value (the CMU convention: `0.45`).
    pub length: f32,
    /// `angle`: the unit of `axis`, `orientation`, `limits` and the AMC values.
    pub angle: AngleUnit,
}

impl Default for AsfUnits {
    fn default() -> Self {
        Self { mass: 1.0, length: 1.0, angle: AngleUnit::Degrees }
    }
}

/// One channel of a bone (`dof`) or of the root (`order`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum AsfChannel {
    /// Translation along X.
    Tx,
    /// Translation along Y.
    Ty,
    /// Translation along Z.
    Tz,
    /// Rotation about X.
    Rx,
    /// Rotation about Y.
    Ry,
    /// Rotation about Z.
    Rz,
    /// Change of length along the bone.
    L,
}

impl AsfChannel {
    fn parse(token: &str) -> Option<Self> {
        Some(match token.to_ascii_lowercase().as_str() {
            "tx" => Self::Tx,
            "ty" => Self::Ty,
            "tz" => Self::Tz,
            "rx" => Self::Rx,
            "ry" => Self::Ry,
            "rz" => Self::Rz,
            "l" => Self::L,
            _ => return None,
        })
    }

    /// The rotation axis (0 = X, 1 = Y, 2 = Z) of a rotation channel.
    #[must_use]
    pub const fn rotation_axis(self) -> Option<usize> {
        match self {
            Self::Rx => Some(0),
            Self::Ry => Some(1),
            Self::Rz => Some(2),
            _ => None,
        }
    }

    /// The translation axis (0 = X, 1 = Y, 2 = Z) of a translation channel.
    #[must_use]
    pub const fn translation_axis(self) -> Option<usize> {
        match self {
            Self::Tx => Some(0),
            Self::Ty => Some(1),
            Self::Tz => Some(2),
            _ => None,
        }
    }
}

/// The order in which three rotations about X, Y and Z are applied (`axis XYZ`: X first).
///
/// Acclaim applies the first-named rotation first, so in column-vector form `XYZ` is
/// `Rz · Ry · Rx`: glam's extrinsic [`EulerRot::XYZEx`]. Always a permutation of the three
/// axes (made by [`from_axes`](Self::from_axes), which checks it, or read from a file).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct AxisOrder([usize; 3]);

impl Default for AxisOrder {
    fn default() -> Self {
        Self([0, 1, 2])
    }
}

impl AxisOrder {
    /// The order applying the rotations about `axes` (0 = x, 1 = y, 2 = z) first to last;
    /// `None` unless it names each axis once.
    #[must_use]
    pub fn from_axes(axes: [usize; 3]) -> Option<Self> {
        let mut sorted = axes;
        sorted.sort_unstable();
        (sorted == [0, 1, 2]).then_some(Self(axes))
    }

    /// The axes (0 = x, 1 = y, 2 = z) in the order their rotations apply.
    #[must_use]
    pub const fn axes(self) -> [usize; 3] {
        self.0
    }

    fn parse(token: &str) -> Option<Self> {
        let bytes = token.as_bytes();
        if bytes.len() != 3 {
            return None;
        }
        let mut axes = [0; 3];
        for (slot, b) in axes.iter_mut().zip(bytes) {
            *slot = match b.to_ascii_uppercase() {
                b'X' => 0,
                b'Y' => 1,
                b'Z' => 2,
                _ => return None,
            };
        }
        (axes[0] != axes[1] && axes[1] != axes[2] && axes[0] != axes[2]).then_some(Self(axes))
    }

    /// The glam order whose angle `i` turns about axis `self.0[i]`, applied first to last.
    #[must_use]
    pub const fn euler(self) -> EulerRot {
        match self.0 {
            [0, 1, 2] => EulerRot::XYZEx,
            [0, 2, 1] => EulerRot::XZYEx,
            [1, 0, 2] => EulerRot::YXZEx,
            [1, 2, 0] => EulerRot::YZXEx,
            [2, 0, 1] => EulerRot::ZXYEx,
            _ => EulerRot::ZYXEx,
        }
    }

    /// The rotation by `angles` (radians, indexed by axis: x, y, z) applied in this order.
    #[must_use]
    pub fn rotation(self, angles: Vec3) -> Quat {
        let [a, b, c] = self.0;
        Quat::from_euler(self.euler(), angles[a], angles[b], angles[c])
    }
}

/// The `:root` section.
#[derive(Clone, Debug, PartialEq)]
pub struct AsfRoot {
    /// The channels of the root's line in an AMC file, in order (CMU: `TX TY TZ RX RY RZ`).
    pub order: Vec<AsfChannel>,
    /// The order of the `orientation` rotations.
    pub axis: AxisOrder,
    /// Rest position (file length units).
    pub position: Vec3,
    /// Rest orientation, radians about X, Y, Z, applied in `axis` order.
    pub orientation: Vec3,
}

impl Default for AsfRoot {
    fn default() -> Self {
        Self {
            order: vec![
                AsfChannel::Tx,
                AsfChannel::Ty,
                AsfChannel::Tz,
                AsfChannel::Rx,
                AsfChannel::Ry,
                AsfChannel::Rz,
            ],
            axis: AxisOrder::default(),
            position: Vec3::ZERO,
            orientation: Vec3::ZERO,
        }
    }
}

impl AsfRoot {
    /// The root's axis frame `C` (from `orientation`).
    #[must_use]
    pub fn frame(&self) -> Quat {
        self.axis.rotation(self.orientation)
    }

    /// The rotation order of the root's rotation channels (first listed is applied first).
    #[must_use]
    pub fn rotation_order(&self) -> AxisOrder {
        rotation_order(&self.order)
    }
}

/// One bone of `:bonedata`.
#[derive(Clone, Debug, PartialEq)]
pub struct AsfBone {
    /// `id`, when given.
    pub id: Option<i64>,
    /// `name`.
    pub name: String,
    /// Index of the parent in [`AsfSkeleton::bones`]; `None` when the parent is the root.
    pub parent: Option<usize>,
    /// `direction`: unit vector from this bone's joint to its end, in world axes at rest.
    pub direction: Vec3,
    /// `length` (file length units).
    pub length: f32,
    /// `axis`: the bone's axis frame `C`, radians about X, Y, Z applied in `axis_order`.
    pub axis: Vec3,
    /// The order of `axis`.
    pub axis_order: AxisOrder,
    /// `dof`, in the file's order: the order of this bone's values on an AMC line.
    pub dof: Vec<AsfChannel>,
    /// `limits`, one `(min, max)` per entry of `dof` (rotations in radians, translations in file
    /// length units); `(-inf, inf)` when the file gives none.
    pub limits: Vec<(f32, f32)>,
}

impl AsfBone {
    /// The axis frame `C`: the bone's local rotation is `C · R(dof angles) · C⁻¹`.
    #[must_use]
    pub fn frame(&self) -> Quat {
        self.axis_order.rotation(self.axis)
    }

    /// The order the rotation channels are applied in: the order `dof` lists them (CMU:
    /// `rx ry rz`, so `Rz · Ry · Rx`), followed by the axes it does not list.
    #[must_use]
    pub fn rotation_order(&self) -> AxisOrder {
        rotation_order(&self.dof)
    }

    /// The rotation channels of `dof`, in order, with their limits.
    pub fn rotations(&self) -> impl Iterator<Item = (usize, (f32, f32))> + '_ {
        self.dof.iter().zip(&self.limits).filter_map(|(c, l)| c.rotation_axis().map(|a| (a, *l)))
    }

    /// The local rotation `C · R · C⁻¹` for this bone's AMC `values` (in `dof` order, angles in
    /// radians). Missing values count as zero.
    #[must_use]
    pub fn rotation(&self, values: &[f32]) -> Quat {
        let frame = self.frame();
        frame * self.rotation_order().rotation(channel_angles(&self.dof, values)) * frame.conjugate()
    }
}

fn rotation_order(channels: &[AsfChannel]) -> AxisOrder {
    let mut axes = [0usize; 3];
    let mut n = 0;
    for axis in channels.iter().filter_map(|c| c.rotation_axis()).chain(0..3) {
        if n < 3 && !axes[..n].contains(&axis) {
            axes[n] = axis;
            n += 1;
        }
    }
    AxisOrder(axes)
}

/// Rotation angles by axis (x, y, z) from values in `channels` order.
#[must_use]
pub fn channel_angles(channels: &[AsfChannel], values: &[f32]) -> Vec3 {
    let mut angles = Vec3::ZERO;
    for (c, v) in channels.iter().zip(values) {
        if let Some(axis) = c.rotation_axis() {
            angles[axis] = *v;
        }
    }
    angles
}

/// Translation by axis (x, y, z) from values in `channels` order.
#[must_use]
pub fn channel_translation(channels: &[AsfChannel], values: &[f32]) -> Vec3 {
    let mut t = Vec3::ZERO;
    for (c, v) in channels.iter().zip(values) {
        if let Some(axis) = c.translation_axis() {
            t[axis] = *v;
        }
    }
    t
}

/// A parsed Acclaim skeleton (`.asf`).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct AsfSkeleton {
    /// `:version`.
    pub version: Option<String>,
    /// `:name`.
    pub name: Option<String>,
    /// `:units`.
    pub units: AsfUnits,
    /// `:documentation` text.
    pub documentation: String,
    /// `:root`.
    pub root: AsfRoot,
    bones: Vec<AsfBone>,
    /// Names of sections the parser did not know and skipped.
    pub skipped_sections: Vec<String>,
}

/// One whitespace-separated token and its 1-based line.
#[derive(Clone, Copy)]
struct Token<'a> {
    line: usize,
    text: &'a str,
}

/// Splits a file into tokens: `#` comments dropped, parentheses made tokens of their own, and the
/// free text of `:documentation` kept apart.
fn tokenize(text: &str) -> (Vec<Token<'_>>, String) {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut tokens = Vec::new();
    let mut documentation = String::new();
    let mut in_doc = false;
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let content = raw.split('#').next().unwrap_or("");
        let trimmed = content.trim();
        if in_doc {
            if trimmed.starts_with(':') {
                in_doc = false;
            } else {
                documentation.push_str(trimmed);
                documentation.push('\n');
                continue;
            }
        }
        // The keyword alone on its line, or followed by the first line of text.
        let keyword = ":documentation";
        if trimmed.get(..keyword.len()).is_some_and(|k| k.eq_ignore_ascii_case(keyword))
            && trimmed[keyword.len()..].chars().next().is_none_or(char::is_whitespace)
        {
            in_doc = true;
            tokens.push(Token { line, text: &trimmed[..keyword.len()] });
            let first = trimmed[keyword.len()..].trim();
            if !first.is_empty() {
                documentation.push_str(first);
                documentation.push('\n');
            }
            continue;
        }
        let mut rest = content;
        while !rest.is_empty() {
            rest = rest.trim_start();
            if rest.is_empty() {
                break;
            }
            if rest.starts_with(['(', ')', ',']) {
                if !rest.starts_with(',') {
                    tokens.push(Token { line, text: &rest[..1] });
                }
                rest = &rest[1..];
                continue;
            }
            let end =
                rest.find(|c: char| c.is_whitespace() || matches!(c, '(' | ')' | ',')).unwrap_or(rest.len());
            tokens.push(Token { line, text: &rest[..end] });
            rest = &rest[end..];
        }
    }
    (tokens, documentation.trim_end().to_owned())
}

/// A cursor over tokens with the error messages the parsers share.
struct Cursor<'a> {
    tokens: Vec<Token<'a>>,
    at: usize,
}

impl<'a> Cursor<'a> {
    fn peek(&self) -> Option<Token<'a>> {
        self.tokens.get(self.at).copied()
    }

    fn next(&mut self) -> Option<Token<'a>> {
        let t = self.peek();
        self.at += usize::from(t.is_some());
        t
    }

    /// Line of the current token (or of the last one at the end of the file).
    fn line(&self) -> usize {
        self.peek().or_else(|| self.tokens.last().copied()).map_or(0, |t| t.line)
    }

    /// The value after the keyword `after`: the next token, unless it is a section or the file
    /// ends (the error's line is the one of what was found instead).
    fn word(&mut self, after: &str) -> Result<Token<'a>, AsfError> {
        match self.next() {
            Some(t) if !t.text.starts_with(':') => Ok(t),
            Some(t) => {
                Err(AsfError::new(t.line, format!("expected a value after `{after}`, found `{}`", t.text)))
            }
            None => Err(AsfError::new(
                self.line(),
                format!("expected a value after `{after}`, found the end of the file"),
            )),
        }
    }

    /// A number after `keyword` (value `found` of `count`), finite unless `allow_infinite`.
    fn number(
        &mut self,
        keyword: Token<'_>,
        count: usize,
        found: usize,
        allow_infinite: bool,
    ) -> Result<f32, AsfError> {
        let (line, keyword) = (keyword.line, keyword.text);
        let Some(t) = self.peek().filter(|t| !is_keyword(t.text)) else {
            return Err(AsfError::new(
                line,
                format!(
                    "expected {count} value{} after `{keyword}`, found {found}",
                    if count == 1 { "" } else { "s" }
                ),
            ));
        };
        let value = parse_number(t.text).ok_or_else(|| {
            AsfError::new(t.line, format!("expected a number after `{keyword}`, found `{}`", t.text))
        })?;
        // Only a written infinity is one: a number too large for f32 (`1e39`) is an error, not
        // an unlimited side of a limit.
        let written_infinity =
            matches!(t.text.to_ascii_lowercase().trim_start_matches(['+', '-']), "inf" | "infinity");
        if value.is_nan() || (value.is_infinite() && !(allow_infinite && written_infinity)) {
            return Err(AsfError::new(
                t.line,
                format!("`{}` after `{keyword}` is not a finite number", t.text),
            ));
        }
        self.at += 1;
        Ok(value)
    }

    /// The channels after `keyword` up to the next keyword, each at most once; `allowed` lists
    /// them for the error message.
    fn channels(&mut self, keyword: &str, allowed: &str) -> Result<Vec<AsfChannel>, AsfError> {
        let mut channels = Vec::new();
        while let Some(v) = self.peek().filter(|v| !is_keyword(v.text)) {
            let channel = AsfChannel::parse(v.text).ok_or_else(|| {
                AsfError::new(
                    v.line,
                    format!("expected a channel ({allowed}) after `{keyword}`, found `{}`", v.text),
                )
            })?;
            if channels.contains(&channel) {
                return Err(AsfError::new(
                    v.line,
                    format!("channel `{}` appears twice in `{keyword}`", v.text),
                ));
            }
            channels.push(channel);
            self.next();
        }
        Ok(channels)
    }

    /// Three numbers, optionally in parentheses (`(0.34, -0.94, 0)`: the spec takes them and
    /// commas as whitespace).
    fn vec3(&mut self, keyword: Token<'_>) -> Result<Vec3, AsfError> {
        let open = self.peek().is_some_and(|v| v.text == "(");
        if open {
            self.next();
        }
        let mut v = Vec3::ZERO;
        for i in 0..3 {
            v[i] = self.number(keyword, 3, i, false)?;
        }
        if open && self.peek().is_some_and(|v| v.text == ")") {
            self.next();
        }
        Ok(v)
    }
}

fn parse_number(text: &str) -> Option<f32> {
    match text.to_ascii_lowercase().as_str() {
        "inf" | "+inf" | "infinity" => Some(f32::INFINITY),
        "-inf" | "-infinity" => Some(f32::NEG_INFINITY),
        "nan" | "+nan" | "-nan" => None,
        _ => text.parse::<f32>().ok(),
    }
}

/// Words that end a list of values inside a section.
fn is_keyword(text: &str) -> bool {
    text.starts_with(':')
        || matches!(
            text.to_ascii_lowercase().as_str(),
            "begin"
                | "end"
                | "id"
                | "name"
                | "direction"
                | "length"
                | "axis"
                | "dof"
                | "limits"
                | "bodymass"
                | "cofmass"
                | "order"
                | "position"
                | "orientation"
                | "mass"
                | "angle"
        )
}

impl AsfSkeleton {
    /// The bones of `:bonedata`, in file order, with their parents from `:hierarchy`
    /// ([`Self::depth_first`] orders them parents first).
    #[must_use]
    pub fn bones(&self) -> &[AsfBone] {
        &self.bones
    }

    /// The bone called `name`.
    #[must_use]
    pub fn bone(&self, name: &str) -> Option<&AsfBone> {
        self.bone_index(name).map(|i| &self.bones[i])
    }

    /// Index of the bone called `name` (case-sensitive, as the files are).
    #[must_use]
    pub fn bone_index(&self, name: &str) -> Option<usize> {
        self.bones.iter().position(|b| b.name == name)
    }

    /// Bone indices ordered so that every parent comes before its children.
    #[must_use]
    pub fn depth_first(&self) -> Vec<usize> {
        let n = self.bones.len();
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); n];
        let mut stack = Vec::new();
        for (i, bone) in self.bones.iter().enumerate().rev() {
            match bone.parent {
                Some(p) if p < n => children[p].push(i),
                Some(_) => {}
                None => stack.push(i),
            }
        }
        let mut order = Vec::with_capacity(n);
        while let Some(i) = stack.pop() {
            order.push(i);
            stack.extend(children[i].iter().copied());
        }
        order
    }

    /// Metres per file length unit under the CMU convention (lengths are inches × `length`).
    #[must_use]
    pub fn meters_per_unit(&self) -> f32 {
        0.0254 / self.units.length
    }

    /// The offset of `bone`'s joint from its parent's joint at rest (file units, world axes): the
    /// parent's `direction · length`; zero for children of the root, which start at the root.
    ///
    /// # Panics
    /// If `bone` is not an index into [`bones`](Self::bones), like indexing a slice.
    #[must_use]
    pub fn offset(&self, bone: usize) -> Vec3 {
        match self.bones[bone].parent {
            Some(p) => self.bones[p].direction * self.bones[p].length,
            None => Vec3::ZERO,
        }
    }

    /// Parses an ASF file.
    ///
    /// # Errors
    /// An [`AsfError`] with the line and what was expected, for anything the format does not
    /// allow: wrong value counts, non-numeric or non-finite values, unknown `dof` channels, bones
    /// without a name, duplicate names, unknown names or cycles in `:hierarchy`, bones that
    /// `:hierarchy` leaves out, a missing `:bonedata`.
    pub fn parse(text: &str) -> Result<Self, AsfError> {
        let (tokens, documentation) = tokenize(text);
        let mut c = Cursor { tokens, at: 0 };
        let mut skeleton = Self { documentation, ..Self::default() };
        let mut seen_bonedata = false;
        let mut hierarchy: Option<Vec<(usize, usize, Option<usize>)>> = None; // (line, child, parent)
        let mut seen: Vec<String> = Vec::new();
        while let Some(t) = c.next() {
            let section = t.text.to_ascii_lowercase();
            if !section.starts_with(':') {
                return Err(AsfError::new(
                    t.line,
                    format!("expected a section such as `:bonedata`, found `{}`", t.text),
                ));
            }
            // Later sections depend on earlier ones (angles on `:units`, `:hierarchy` on the
            // bones), so each may appear once, and `:units` before the sections that use it.
            if matches!(section.as_str(), ":units" | ":root" | ":bonedata" | ":hierarchy") {
                if seen.contains(&section) {
                    return Err(AsfError::new(t.line, format!("section `{}` appears twice", t.text)));
                }
                if section == ":units" && (seen.iter().any(|s| s == ":root" || s == ":bonedata")) {
                    return Err(AsfError::new(t.line, "`:units` must come before `:root` and `:bonedata`"));
                }
                seen.push(section.clone());
            }
            match section.as_str() {
                ":version" => skeleton.version = Some(c.word(":version")?.text.to_owned()),
                ":name" => skeleton.name = Some(c.word(":name")?.text.to_owned()),
                ":documentation" => {}
                ":units" => skeleton.units = parse_units(&mut c)?,
                ":root" => skeleton.root = parse_root(&mut c, skeleton.units.angle)?,
                ":bonedata" => {
                    skeleton.bones = parse_bonedata(&mut c, skeleton.units.angle)?;
                    seen_bonedata = true;
                }
                ":hierarchy" => {
                    if !seen_bonedata {
                        return Err(AsfError::new(t.line, "`:hierarchy` must come after `:bonedata`"));
                    }
                    hierarchy = Some(parse_hierarchy(&mut c, &skeleton.bones)?);
                }
                _ => {
                    skeleton.skipped_sections.push(t.text.to_owned());
                    while c.peek().is_some_and(|t| !t.text.starts_with(':')) {
                        c.next();
                    }
                }
            }
        }
        if !seen_bonedata {
            return Err(AsfError::new(0, "the file has no `:bonedata` section"));
        }
        let Some(hierarchy) = hierarchy else {
            return Err(AsfError::new(0, "the file has no `:hierarchy` section"));
        };
        let mut parent_line = vec![None; skeleton.bones.len()];
        for (line, child, parent) in hierarchy {
            if parent_line[child].is_some() {
                return Err(AsfError::new(
                    line,
                    format!("bone `{}` has two parents in `:hierarchy`", skeleton.bones[child].name),
                ));
            }
            parent_line[child] = Some(line);
            skeleton.bones[child].parent = parent;
        }
        if let Some(i) = parent_line.iter().position(Option::is_none) {
            return Err(AsfError::new(
                0,
                format!("bone `{}` is not in `:hierarchy`", skeleton.bones[i].name),
            ));
        }
        // Every chain of parents must end at the root: exactly the bones a depth-first walk
        // from the root reaches (one pass, however many bones).
        let reached = skeleton.depth_first();
        if reached.len() < skeleton.bones.len() {
            let mut seen = vec![false; skeleton.bones.len()];
            for &i in &reached {
                seen[i] = true;
            }
            // A bone the walk missed hangs from a cycle, or is on one: its parents, followed
            // up, come back to a bone of the cycle, the first one seen twice.
            let mut start = seen.iter().position(|&s| !s).unwrap_or(0);
            let mut on_path = vec![false; skeleton.bones.len()];
            while !on_path[start] {
                on_path[start] = true;
                match skeleton.bones[start].parent {
                    Some(p) => start = p,
                    None => break,
                }
            }
            return Err(AsfError::new(
                parent_line[start].unwrap_or(0),
                format!("`:hierarchy` has a cycle through bone `{}`", skeleton.bones[start].name),
            ));
        }
        // Every point of the skeleton, in any pose, must be finite in metres: a bone's tip is at
        // most the root's distance plus the lengths down to it (a huge `length` at a small unit,
        // or many long bones in a row, would overflow).
        let scale = skeleton.meters_per_unit();
        let root_distance = (skeleton.root.position * scale).length();
        if !root_distance.is_finite() {
            return Err(AsfError::new(0, "the root `position` is too far to place in metres"));
        }
        let mut tip_distance = vec![0.0_f32; skeleton.bones.len()];
        for &i in &reached {
            let bone = &skeleton.bones[i];
            let base = bone.parent.map_or(root_distance, |p| tip_distance[p]);
            tip_distance[i] = base + bone.length * scale;
            if !(tip_distance[i].is_finite() && (bone.direction * bone.length * scale).is_finite()) {
                return Err(AsfError::new(
                    0,
                    format!("bone `{}` ends too far from the origin to place in metres", bone.name),
                ));
            }
        }
        Ok(skeleton)
    }
}

fn parse_units(c: &mut Cursor<'_>) -> Result<AsfUnits, AsfError> {
    let mut units = AsfUnits::default();
    while let Some(t) = c.peek().filter(|t| !t.text.starts_with(':')) {
        c.next();
        match t.text.to_ascii_lowercase().as_str() {
            "mass" => units.mass = c.number(t, 1, 0, false)?,
            "length" => {
                units.length = c.number(t, 1, 0, false)?;
                if !(units.length > 0.0) {
                    return Err(AsfError::new(t.line, "the `length` unit must be positive"));
                }
                if !(0.0254 / units.length).is_normal() {
                    return Err(AsfError::new(
                        t.line,
                        format!("the `length` unit {} gives no usable scale (metres per unit)", units.length),
                    ));
                }
            }
            "angle" => {
                let v = c.word("angle")?;
                units.angle = match v.text.to_ascii_lowercase().as_str() {
                    "deg" | "degree" | "degrees" => AngleUnit::Degrees,
                    "rad" | "radian" | "radians" => AngleUnit::Radians,
                    other => {
                        return Err(AsfError::new(
                            v.line,
                            format!("expected `deg` or `rad` after `angle`, found `{other}`"),
                        ));
                    }
                };
            }
            // Other unit names (some exporters add `time`): one value, kept by nobody.
            _ => {
                c.word(t.text)?;
            }
        }
    }
    Ok(units)
}

fn parse_root(c: &mut Cursor<'_>, angle: AngleUnit) -> Result<AsfRoot, AsfError> {
    let mut root = AsfRoot::default();
    while let Some(t) = c.peek().filter(|t| !t.text.starts_with(':')) {
        c.next();
        match t.text.to_ascii_lowercase().as_str() {
            "order" => {
                let line = t.line;
                root.order = c.channels("order", "TX TY TZ RX RY RZ")?;
                // A root has no bone to stretch: its channels are translations and rotations.
                if root.order.contains(&AsfChannel::L) {
                    return Err(AsfError::new(line, "`L` is not a root channel (TX TY TZ RX RY RZ)"));
                }
            }
            "axis" => {
                let v = c.word("axis")?;
                root.axis = AxisOrder::parse(v.text).ok_or_else(|| {
                    AsfError::new(
                        v.line,
                        format!("expected an axis order such as `XYZ` after `axis`, found `{}`", v.text),
                    )
                })?;
            }
            "position" => root.position = c.vec3(t)?,
            "orientation" => root.orientation = c.vec3(t)?.map(|a| angle.to_radians(a)),
            other => {
                return Err(AsfError::new(
                    t.line,
                    format!(
                        "expected `order`, `axis`, `position` or `orientation` in `:root`, found `{other}`"
                    ),
                ));
            }
        }
    }
    Ok(root)
}

fn parse_bonedata(c: &mut Cursor<'_>, angle: AngleUnit) -> Result<Vec<AsfBone>, AsfError> {
    let mut bones: Vec<AsfBone> = Vec::new();
    let mut names = std::collections::HashSet::new();
    let mut ids = std::collections::HashSet::new();
    while let Some(t) = c.peek().filter(|t| !t.text.starts_with(':')) {
        c.next();
        if !t.text.eq_ignore_ascii_case("begin") {
            return Err(AsfError::new(
                t.line,
                format!("expected `begin` in `:bonedata`, found `{}`", t.text),
            ));
        }
        let begin_line = t.line;
        let mut bone = AsfBone {
            id: None,
            name: String::new(),
            parent: None,
            direction: Vec3::ZERO,
            length: 0.0,
            axis: Vec3::ZERO,
            axis_order: AxisOrder::default(),
            dof: Vec::new(),
            limits: Vec::new(),
        };
        let mut limits_given = false;
        loop {
            let Some(t) = c.next() else {
                return Err(AsfError::new(
                    c.line(),
                    format!(
                        "expected `end` for the bone that begins on line {begin_line}, found the end of the file"
                    ),
                ));
            };
            match t.text.to_ascii_lowercase().as_str() {
                "end" => break,
                "id" => {
                    let v = c.word("id")?;
                    bone.id = Some(v.text.parse().map_err(|_| {
                        AsfError::new(v.line, format!("expected an integer after `id`, found `{}`", v.text))
                    })?);
                }
                "name" => bone.name = c.word("name")?.text.to_owned(),
                "direction" => bone.direction = c.vec3(t)?,
                "length" => {
                    bone.length = c.number(t, 1, 0, false)?;
                    if bone.length < 0.0 {
                        return Err(AsfError::new(t.line, "`length` must not be negative"));
                    }
                }
                "axis" => {
                    bone.axis = c.vec3(t)?.map(|a| angle.to_radians(a));
                    let v = c.word("axis")?;
                    bone.axis_order = AxisOrder::parse(v.text).ok_or_else(|| {
                        AsfError::new(v.line, format!("expected an axis order such as `XYZ` after the 3 values of `axis`, found `{}`", v.text))
                    })?;
                }
                "dof" => {
                    if !bone.dof.is_empty() {
                        // The `limits` already given would fall on the wrong channels.
                        return Err(AsfError::new(t.line, "a second `dof` line in one bone"));
                    }
                    bone.dof = c.channels("dof", "rx ry rz tx ty tz l")?;
                }
                "limits" => {
                    let n = bone.dof.len();
                    if n == 0 {
                        return Err(AsfError::new(t.line, "`limits` must follow a `dof` line"));
                    }
                    bone.limits.clear();
                    for found in 0..n {
                        let line = c.line();
                        // The spec takes parentheses (and commas) as whitespace: `(-160 20)` is
                        // usual, `-160 20` and `(-160, 20)` are the same.
                        let open = c.peek().is_some_and(|v| v.text == "(");
                        let number_next = c.peek().is_some_and(|v| parse_number(v.text).is_some());
                        if !(open || number_next) {
                            return Err(AsfError::new(
                                t.line,
                                format!("expected {n} values after `limits`, found {found}"),
                            ));
                        }
                        if open {
                            c.next();
                        }
                        let lo = c.number(t, 2, 0, true)?;
                        let hi = c.number(t, 2, 1, true)?;
                        if open && c.next().is_none_or(|v| v.text != ")") {
                            return Err(AsfError::new(line, "expected `)` after the 2 values of a limit"));
                        }
                        if lo > hi {
                            return Err(AsfError::new(
                                line,
                                format!("limit min {lo} is greater than max {hi}"),
                            ));
                        }
                        if lo == f32::INFINITY || hi == f32::NEG_INFINITY {
                            return Err(AsfError::new(
                                line,
                                format!("limit ({lo} {hi}) leaves no finite value"),
                            ));
                        }
                        let (lo, hi) = if bone.dof[found].rotation_axis().is_some() {
                            (angle.to_radians(lo), angle.to_radians(hi))
                        } else {
                            (lo, hi)
                        };
                        bone.limits.push((lo, hi));
                    }
                    limits_given = true;
                }
                "bodymass" | "cofmass" => {
                    c.number(t, 1, 0, false)?;
                }
                other => {
                    return Err(AsfError::new(
                        t.line,
                        format!(
                            "expected a bone field (id, name, direction, length, axis, dof, limits) or `end`, found `{other}`"
                        ),
                    ));
                }
            }
        }
        if bone.name.is_empty() {
            return Err(AsfError::new(begin_line, "bone has no `name`"));
        }
        if bone.name.eq_ignore_ascii_case("root") || !names.insert(bone.name.clone()) {
            return Err(AsfError::new(begin_line, format!("a bone called `{}` already exists", bone.name)));
        }
        if let Some(id) = bone.id
            && !ids.insert(id)
        {
            return Err(AsfError::new(begin_line, format!("bone `{}` repeats the id {id}", bone.name)));
        }
        // Scaled by its largest component first, so neither a tiny nor a huge direction
        // underflows or overflows on the way to unit length.
        let largest = bone.direction.abs().max_element();
        if largest > 0.0 {
            let d = bone.direction / largest;
            bone.direction = d / d.length();
        } else if bone.length > 0.0 {
            return Err(AsfError::new(begin_line, format!("bone `{}` has a zero `direction`", bone.name)));
        }
        if !limits_given {
            bone.limits = vec![(f32::NEG_INFINITY, f32::INFINITY); bone.dof.len()];
        }
        if bone.limits.len() != bone.dof.len() {
            return Err(AsfError::new(
                begin_line,
                format!(
                    "bone `{}` has {} `dof` but {} `limits`",
                    bone.name,
                    bone.dof.len(),
                    bone.limits.len()
                ),
            ));
        }
        bones.push(bone);
    }
    Ok(bones)
}

/// `:hierarchy begin parent child... end`: one parent per line.
fn parse_hierarchy(
    c: &mut Cursor<'_>,
    bones: &[AsfBone],
) -> Result<Vec<(usize, usize, Option<usize>)>, AsfError> {
    let line = c.line();
    if !c.next().is_some_and(|t| t.text.eq_ignore_ascii_case("begin")) {
        return Err(AsfError::new(line, "expected `begin` after `:hierarchy`"));
    }
    let index: std::collections::HashMap<&str, usize> =
        bones.iter().enumerate().map(|(i, b)| (b.name.as_str(), i)).collect();
    let find = |t: Token<'_>| -> Result<Option<usize>, AsfError> {
        if t.text.eq_ignore_ascii_case("root") {
            return Ok(None);
        }
        index
            .get(t.text)
            .copied()
            .map(Some)
            .ok_or_else(|| AsfError::new(t.line, format!("unknown bone `{}` in `:hierarchy`", t.text)))
    };
    let mut links = Vec::new();
    loop {
        let Some(parent) = c.next() else {
            return Err(AsfError::new(
                c.line(),
                "expected `end` to close `:hierarchy`, found the end of the file",
            ));
        };
        if parent.text.eq_ignore_ascii_case("end") {
            break;
        }
        if parent.text.starts_with(':') {
            return Err(AsfError::new(
                parent.line,
                format!("expected `end` to close `:hierarchy`, found `{}`", parent.text),
            ));
        }
        let p = find(parent)?;
        let mut children = 0;
        while let Some(child) = c.peek().filter(|t| t.line == parent.line) {
            c.next();
            let Some(index) = find(child)? else {
                return Err(AsfError::new(child.line, "`root` cannot be a child"));
            };
            if Some(index) == p {
                return Err(AsfError::new(
                    child.line,
                    format!("bone `{}` cannot be its own parent", child.text),
                ));
            }
            links.push((child.line, index, p));
            children += 1;
        }
        if children == 0 {
            return Err(AsfError::new(
                parent.line,
                format!("expected children after `{}` in `:hierarchy`", parent.text),
            ));
        }
    }
    Ok(links)
}

/// One frame of an AMC motion.
#[derive(Clone, Debug, Default)]
pub struct AmcFrame {
    /// The frame number as written in the file.
    pub number: u64,
    /// The root's values, in [`AsfRoot::order`] (angles in radians, translations in file units);
    /// empty when the frame does not mention the root.
    pub root: Vec<f32>,
    /// The bones the frame mentions, sorted by index: (bone, start, end) of its values in
    /// `values`. Its memory grows with the lines the file gives, never with the skeleton.
    entries: Vec<(usize, usize, usize)>,
    values: Vec<f32>,
}

/// A parsed Acclaim motion (`.amc`) for one skeleton.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct AmcMotion {
    /// The file said `:FULLY-SPECIFIED` (and every frame gives the root and every bone with a
    /// `dof`: the parser checks it).
    pub fully_specified: bool,
    /// The unit the file's angles were in (`:DEGREES`, `:RADIANS`, or the skeleton's).
    pub angle: AngleUnit,
    frames: Vec<AmcFrame>,
}

/// Frames are equal when they have the same number, root values and bones' values, whatever
/// the order of the file's lines.
impl PartialEq for AmcFrame {
    fn eq(&self, other: &Self) -> bool {
        self.number == other.number && self.root == other.root && self.bones().eq(other.bones())
    }
}

impl AmcFrame {
    /// The values of bone `index` (into [`AsfSkeleton::bones`]) in this frame, in the bone's
    /// `dof` order (angles in radians); empty when the frame does not mention it.
    #[must_use]
    pub fn bone(&self, index: usize) -> &[f32] {
        match self.entries.binary_search_by_key(&index, |&(bone, ..)| bone) {
            Ok(k) => {
                let (_, start, end) = self.entries[k];
                &self.values[start..end]
            }
            Err(_) => &[],
        }
    }

    /// The bones the frame mentions, by increasing index, with their values.
    pub fn bones(&self) -> impl ExactSizeIterator<Item = (usize, &[f32])> + '_ {
        self.entries.iter().map(|&(bone, start, end)| (bone, &self.values[start..end]))
    }
}

impl AmcMotion {
    /// The frames, in file order (numbered consecutively).
    #[must_use]
    pub fn frames(&self) -> &[AmcFrame] {
        &self.frames
    }

    /// Parses an AMC file for `skeleton`.
    ///
    /// # Errors
    /// An [`AsfError`] with the line: values before the first frame number, frame numbers that
    /// do not count up by one, a header (`:DEGREES`, `:RADIANS`, `:FULLY-SPECIFIED`) after the
    /// first frame, unknown bone names, a bone (or the root) given twice in one frame, a frame
    /// of a `:FULLY-SPECIFIED` file that leaves out the root or a bone with a `dof`, wrong
    /// value counts for a bone's `dof` (or the root's `order`), non-numeric or non-finite
    /// values, and a file with no frame.
    pub fn parse(text: &str, skeleton: &AsfSkeleton) -> Result<Self, AsfError> {
        let mut motion = Self { angle: skeleton.units.angle, ..Self::default() };
        let mut current: Option<AmcFrame> = None;
        // Names are looked up in a map, and each bone's last frame is stamped: the time and the
        // memory grow with the file and the skeleton, never with their product.
        let index: std::collections::HashMap<&str, usize> =
            skeleton.bones.iter().enumerate().map(|(i, b)| (b.name.as_str(), i)).collect();
        let mut seen_in = vec![0_usize; skeleton.bones.len()];
        let with_dof = skeleton.bones.iter().filter(|b| !b.dof.is_empty()).count();
        let mut root_seen_in = 0;
        let mut frame_line = 0;
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let content = raw.split('#').next().unwrap_or("").trim();
            if content.is_empty() {
                continue;
            }
            if content.starts_with(':') {
                if current.is_some() || !motion.frames.is_empty() {
                    return Err(AsfError::new(
                        line,
                        format!("the header `{content}` must come before the first frame"),
                    ));
                }
                match content.to_ascii_uppercase().as_str() {
                    ":FULLY-SPECIFIED" => motion.fully_specified = true,
                    ":DEGREES" => motion.angle = AngleUnit::Degrees,
                    ":RADIANS" => motion.angle = AngleUnit::Radians,
                    _ => {}
                }
                continue;
            }
            // (Commas are whitespace, as in the ASF.)
            let mut words = content.split(|c: char| c.is_whitespace() || c == ',').filter(|w| !w.is_empty());
            let first = words.next().unwrap_or("");
            if first.is_empty() {
                // Only separators: a blank line, as in the ASF.
                continue;
            }
            if first.bytes().all(|b| b.is_ascii_digit()) {
                if words.next().is_some() {
                    return Err(AsfError::new(
                        line,
                        format!("expected only a frame number on the line of frame `{first}`"),
                    ));
                }
                let number: u64 = first
                    .parse()
                    .map_err(|_| AsfError::new(line, format!("frame number `{first}` is too large")))?;
                if let Some(frame) = current.take() {
                    let previous = frame.number;
                    motion.finish_frame(frame, skeleton, frame_line, with_dof)?;
                    if previous.checked_add(1) != Some(number) {
                        return Err(AsfError::new(
                            line,
                            format!(
                                "frame {number} follows frame {previous}: frames are numbered one by one"
                            ),
                        ));
                    }
                }
                current = Some(AmcFrame { number, ..AmcFrame::default() });
                frame_line = line;
                continue;
            }
            let Some(frame) = current.as_mut() else {
                return Err(AsfError::new(
                    line,
                    format!("expected a frame number before the values of `{first}`"),
                ));
            };
            // Frames are counted from 1 in `seen_in`, so that 0 means never.
            let ordinal = motion.frames.len() + 1;
            let is_root = first.eq_ignore_ascii_case("root");
            let channels = if is_root {
                if root_seen_in == ordinal {
                    return Err(AsfError::new(
                        line,
                        format!("`{first}` appears twice in frame {}", frame.number),
                    ));
                }
                root_seen_in = ordinal;
                &skeleton.root.order
            } else {
                let bone = *index.get(first).ok_or_else(|| {
                    AsfError::new(line, format!("unknown bone `{first}` (not in the skeleton)"))
                })?;
                if seen_in[bone] == ordinal {
                    return Err(AsfError::new(
                        line,
                        format!("`{first}` appears twice in frame {}", frame.number),
                    ));
                }
                seen_in[bone] = ordinal;
                &skeleton.bones[bone].dof
            };
            let start = frame.values.len();
            for word in words {
                let v = parse_number(word).filter(|v| v.is_finite()).ok_or_else(|| {
                    AsfError::new(line, format!("expected a finite number for `{first}`, found `{word}`"))
                })?;
                frame.values.push(v);
            }
            let count = frame.values.len() - start;
            if count != channels.len() {
                return Err(AsfError::new(
                    line,
                    format!("expected {} values after `{first}`, found {count}", channels.len()),
                ));
            }
            for (v, c) in frame.values[start..].iter_mut().zip(channels) {
                if c.rotation_axis().is_some() {
                    *v = motion.angle.to_radians(*v);
                }
            }
            if is_root {
                frame.root = frame.values.drain(start..).collect();
            } else {
                let bone = index[first];
                frame.entries.push((bone, start, frame.values.len()));
            }
        }
        match current {
            Some(frame) => motion.finish_frame(frame, skeleton, frame_line, with_dof)?,
            None => return Err(AsfError::new(0, "the motion has no frames")),
        }
        Ok(motion)
    }

    /// Sorts a frame's bones by index, checks it against `:FULLY-SPECIFIED` and keeps it
    /// (`line`: where its number is; `with_dof`: how many of the skeleton's bones have a `dof`).
    fn finish_frame(
        &mut self,
        mut frame: AmcFrame,
        skeleton: &AsfSkeleton,
        line: usize,
        with_dof: usize,
    ) -> Result<(), AsfError> {
        frame.entries.sort_unstable_by_key(|&(bone, ..)| bone);
        if self.fully_specified {
            let missing_root = !skeleton.root.order.is_empty() && frame.root.is_empty();
            // Each bone is in a frame at most once: the frame is complete when it has as many
            // bones with a `dof` as the skeleton (counted in the frame's time, not the
            // skeleton's); the skeleton is searched for the missing one only to name it.
            let given_with_dof =
                frame.entries.iter().filter(|&&(bone, ..)| !skeleton.bones[bone].dof.is_empty()).count();
            let given = |i: usize| frame.entries.binary_search_by_key(&i, |&(bone, ..)| bone).is_ok();
            let missing = (given_with_dof < with_dof)
                .then(|| skeleton.bones.iter().enumerate().find(|(i, b)| !b.dof.is_empty() && !given(*i)))
                .flatten();
            let name = if missing_root { Some("root") } else { missing.map(|(_, b)| b.name.as_str()) };
            if let Some(name) = name {
                return Err(AsfError::new(
                    line,
                    format!("frame {} leaves out `{name}`, but the file is `:FULLY-SPECIFIED`", frame.number),
                ));
            }
        }
        frame.entries.shrink_to_fit();
        frame.values.shrink_to_fit();
        self.frames.push(frame);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use glam::Mat3;

    use super::*;

    #[test]
    fn axis_orders_apply_the_first_named_rotation_first() {
        let angles = Vec3::new(0.3, -0.7, 1.1);
        let [rx, ry, rz] = [
            Mat3::from_rotation_x(angles.x),
            Mat3::from_rotation_y(angles.y),
            Mat3::from_rotation_z(angles.z),
        ];
        for (name, matrix) in [
            ("XYZ", rz * ry * rx),
            ("XZY", ry * rz * rx),
            ("YXZ", rz * rx * ry),
            ("YZX", rx * rz * ry),
            ("ZXY", ry * rx * rz),
            ("ZYX", rx * ry * rz),
        ] {
            let order = AxisOrder::parse(name).expect("a valid order");
            let q = order.rotation(angles);
            let expected = Quat::from_mat3(&matrix);
            assert!(q.dot(expected).abs() > 1.0 - 1e-6, "{name}: {q} vs {expected}");
        }
        assert_eq!(AxisOrder::parse("XXY"), None);
        assert_eq!(AxisOrder::parse("XY"), None);
        // Built from axes: only permutations (an axis 3 would index past a Vec3).
        assert_eq!(AxisOrder::from_axes([2, 0, 1]), AxisOrder::parse("ZXY"));
        assert_eq!(AxisOrder::from_axes([2, 0, 1]).map(AxisOrder::axes), Some([2, 0, 1]));
        assert_eq!(AxisOrder::from_axes([0, 1, 3]), None);
        assert_eq!(AxisOrder::from_axes([0, 0, 1]), None);
    }

    #[test]
    fn rotation_order_follows_the_dof_line() {
        use AsfChannel as C;
        assert_eq!(rotation_order(&[C::Rx, C::Ry, C::Rz]).euler(), EulerRot::XYZEx);
        assert_eq!(rotation_order(&[C::Rz, C::Rx]).0, [2, 0, 1]);
        assert_eq!(rotation_order(&[C::Tx, C::Ry]).0, [1, 0, 2]);
        assert_eq!(rotation_order(&[]).0, [0, 1, 2]);
    }

    #[test]
    fn tokens_split_parentheses_and_drop_comments() {
        let (tokens, doc) = tokenize(
            "# header\nlimits (-160.0 20.0)\n  (-inf inf) # note\n:documentation\n  free text (not tokens)\n:root",
        );
        let texts: Vec<_> = tokens.iter().map(|t| (t.line, t.text)).collect();
        assert_eq!(
            texts,
            vec![
                (2, "limits"),
                (2, "("),
                (2, "-160.0"),
                (2, "20.0"),
                (2, ")"),
                (3, "("),
                (3, "-inf"),
                (3, "inf"),
                (3, ")"),
                (4, ":documentation"),
                (6, ":root"),
            ]
        );
        assert_eq!(doc, "free text (not tokens)");
    }

    #[test]
    fn bone_rotation_is_c_r_c_inverse() {
        let bone = AsfBone {
            id: None,
            name: "b".into(),
            parent: None,
            direction: Vec3::X,
            length: 1.0,
            axis: Vec3::new(0.0, 0.0, core::f32::consts::FRAC_PI_2),
            axis_order: AxisOrder::default(),
            dof: vec![AsfChannel::Rx],
            limits: vec![(-1.0, 1.0)],
        };
        // C turns X onto Y, so `rx` turns about world Y.
        let q = bone.rotation(&[0.5]);
        assert!(q.dot(Quat::from_rotation_y(0.5)).abs() > 1.0 - 1e-6, "{q}");
    }
}
