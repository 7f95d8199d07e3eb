//! The MuJoCo C library, loaded at run time, and a safe handle on one simulation ([`Sim`]).
//!
//! Why by hand: the MuJoCo tasks need a dozen functions and a few arrays of `mjModel` and
//! `mjData`. The functions are loaded with `libloading` from the library the build fetched
//! (`build.rs`; `ARA3C_MUJOCO_DIR` points at another), so a binary without it still starts and
//! says what to do; the arrays are read through `shim.c`, compiled against the same version's
//! headers, so no struct layout is restated here. The library's errors and warnings go to our
//! handlers: a warning is kept for the caller to report, an error (which MuJoCo does not expect
//! its handler to return from) prints one line and exits non-zero instead of MuJoCo's abort.

use super::super::EnvError;
use std::ffi::{c_char, c_int, CStr, CString};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

/// The MuJoCo version whose headers the accessors were compiled against: the library loaded
/// must be this one.
pub const MUJOCO_VERSION: &str = "3.17.0";

#[repr(C)]
pub struct MjModel {
    _opaque: [u8; 0],
}
#[repr(C)]
pub struct MjData {
    _opaque: [u8; 0],
}

type LoadXml = unsafe extern "C" fn(*const c_char, *const u8, *mut c_char, c_int) -> *mut MjModel;
type ModelFn = unsafe extern "C" fn(*const MjModel, *mut MjData);
type CopyModel = unsafe extern "C" fn(*mut MjModel, *const MjModel) -> *mut MjModel;
type MakeData = unsafe extern "C" fn(*const MjModel) -> *mut MjData;
type SetConst = unsafe extern "C" fn(*mut MjModel, *mut MjData);
type Name2Id = unsafe extern "C" fn(*const MjModel, c_int, *const c_char) -> c_int;
type Handler = unsafe extern "C" fn(*const c_char);

/// The library's functions.
struct Api {
    _lib: libloading::Library,
    load_xml: LoadXml,
    copy_model: CopyModel,
    delete_model: unsafe extern "C" fn(*mut MjModel),
    make_data: MakeData,
    delete_data: unsafe extern "C" fn(*mut MjData),
    reset_data: ModelFn,
    forward: ModelFn,
    step: ModelFn,
    rne_post_constraint: ModelFn,
    set_const: SetConst,
    name2id: Name2Id,
}

/// Warnings MuJoCo raised since they were last taken (loading a model, stepping).
static WARNINGS: Mutex<Vec<String>> = Mutex::new(Vec::new());

unsafe extern "C" fn on_warning(msg: *const c_char) {
    let text = unsafe { CStr::from_ptr(msg) }
        .to_string_lossy()
        .trim()
        .to_string();
    let mut w = WARNINGS.lock().unwrap_or_else(|p| p.into_inner());
    if w.len() < 16 {
        w.push(text);
    }
}

unsafe extern "C" fn on_error(msg: *const c_char) {
    // MuJoCo's error handler must not return (the library would carry on in a broken state),
    // and unwinding through C is undefined: one line, then exit, as any fatal error does here.
    let text = unsafe { CStr::from_ptr(msg) }.to_string_lossy();
    eprintln!("error: MuJoCo: {}", text.trim());
    std::process::exit(1);
}

/// The library file to load: `ARA3C_MUJOCO_DIR`'s, else the one the build fetched.
pub fn library_path() -> PathBuf {
    match std::env::var_os("ARA3C_MUJOCO_DIR") {
        Some(dir) => PathBuf::from(dir).join(format!("libmujoco.so.{MUJOCO_VERSION}")),
        None => PathBuf::from(option_env!("ARA3C_MUJOCO_LIB").unwrap_or_default()),
    }
}

/// The folder of Gymnasium's MJCF files: `ARA3C_GYMNASIUM_ASSETS`, else the build's.
pub fn assets_dir() -> PathBuf {
    match std::env::var_os("ARA3C_GYMNASIUM_ASSETS") {
        Some(dir) => PathBuf::from(dir),
        None => PathBuf::from(option_env!("ARA3C_MUJOCO_ASSETS_DEFAULT").unwrap_or_default()),
    }
}

fn load_api() -> Result<Api, String> {
    if !cfg!(ara3c_mujoco) {
        return Err(format!(
            "this ara3c was built without MuJoCo ({}): rebuild with PyPI reachable, or set \
             ARA3C_MUJOCO_DIR to a folder holding MuJoCo {MUJOCO_VERSION}'s \
             libmujoco.so.{MUJOCO_VERSION} and include/ and rebuild",
            env!("ARA3C_MUJOCO_MISSING")
        ));
    }
    let path = library_path();
    if !path.is_file() {
        return Err(format!(
            "the MuJoCo library {} does not exist (set ARA3C_MUJOCO_DIR to a folder holding \
             MuJoCo {MUJOCO_VERSION}'s libmujoco.so.{MUJOCO_VERSION}, or rebuild to fetch it)",
            path.display()
        ));
    }
    // SAFETY: loading MuJoCo runs no initialisers with preconditions of ours.
    let lib = unsafe { libloading::Library::new(&path) }
        .map_err(|e| format!("cannot load the MuJoCo library {}: {e}", path.display()))?;
    macro_rules! sym {
        ($name:literal) => {
            // SAFETY: the symbol has the C signature of the field it is stored in (mujoco.h).
            *unsafe { lib.get(concat!($name, "\0").as_bytes()) }.map_err(|e| {
                format!("the MuJoCo library {} lacks {}: {e}", path.display(), $name)
            })?
        };
    }
    let version: unsafe extern "C" fn() -> *const c_char = sym!("mj_versionString");
    // SAFETY: mj_versionString returns a static NUL-terminated string.
    let found = unsafe { CStr::from_ptr(version()) }
        .to_string_lossy()
        .to_string();
    if found != MUJOCO_VERSION {
        return Err(format!(
            "{} is MuJoCo {found}, but ara3c was built for MuJoCo {MUJOCO_VERSION} (point \
             ARA3C_MUJOCO_DIR at a {MUJOCO_VERSION} library)",
            path.display()
        ));
    }
    // The handlers are global variables of the library (`mju_user_error`, `mju_user_warning`).
    for (name, handler) in [
        ("mju_user_error\0", on_error as Handler),
        ("mju_user_warning\0", on_warning as Handler),
    ] {
        // SAFETY: the symbol is a `void (*)(const char*)` variable; we store a function of
        // that type in it before any other MuJoCo call.
        unsafe {
            let slot: libloading::Symbol<*mut Option<Handler>> = lib
                .get(name.as_bytes())
                .map_err(|e| format!("the MuJoCo library lacks {name}: {e}"))?;
            **slot = Some(handler);
        }
    }
    Ok(Api {
        load_xml: sym!("mj_loadXML"),
        copy_model: sym!("mj_copyModel"),
        delete_model: sym!("mj_deleteModel"),
        make_data: sym!("mj_makeData"),
        delete_data: sym!("mj_deleteData"),
        reset_data: sym!("mj_resetData"),
        forward: sym!("mj_forward"),
        step: sym!("mj_step"),
        rne_post_constraint: sym!("mj_rnePostConstraint"),
        set_const: sym!("mj_setConst"),
        name2id: sym!("mj_name2id"),
        _lib: lib,
    })
}

fn api() -> Result<&'static Api, EnvError> {
    static API: OnceLock<Result<Api, String>> = OnceLock::new();
    API.get_or_init(load_api)
        .as_ref()
        .map_err(|e| EnvError::Mujoco(e.clone()))
}

/// The linked MuJoCo's version, or why there is none.
pub fn version() -> Result<&'static str, EnvError> {
    api().map(|_| MUJOCO_VERSION)
}

/// Takes the warnings MuJoCo raised since the last call.
pub fn take_warnings() -> Vec<String> {
    std::mem::take(&mut *WARNINGS.lock().unwrap_or_else(|p| p.into_inner()))
}

/// A compiled model (parsed once per file, shared read-only; each [`Sim`] copies it).
struct Compiled(*mut MjModel);
// SAFETY: a compiled model is only read (mj_copyModel) after it was made, from any thread.
unsafe impl Send for Compiled {}

/// Checks that the library loads and the model in `path` compiles (parsed once per process),
/// so that a missing library or model is reported before anything else starts.
pub fn check_model(path: &Path) -> Result<(), EnvError> {
    compiled(api()?, path).map(|_| ())
}

/// Model sizes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sizes {
    pub nq: usize,
    pub nv: usize,
    pub nu: usize,
    pub na: usize,
    pub nbody: usize,
    pub ngeom: usize,
}

/// One simulation: its own model (so that its parameters can change) and data.
pub struct Sim {
    api: &'static Api,
    m: *mut MjModel,
    d: *mut MjData,
    pub sizes: Sizes,
}

// SAFETY: a Sim owns its model and data; MuJoCo's functions on distinct model/data pairs are
// safe from different threads.
unsafe impl Send for Sim {}

impl Drop for Sim {
    fn drop(&mut self) {
        // SAFETY: both were made by this Sim and are freed once.
        unsafe {
            (self.api.delete_data)(self.d);
            (self.api.delete_model)(self.m);
        }
    }
}

/// Parses `path` once per process (MuJoCo's parser is the slow part of making a task).
fn compiled(api: &'static Api, path: &Path) -> Result<*const MjModel, EnvError> {
    static CACHE: Mutex<Vec<(PathBuf, Compiled)>> = Mutex::new(Vec::new());
    let mut cache = CACHE.lock().unwrap_or_else(|p| p.into_inner());
    if let Some((_, c)) = cache.iter().find(|(p, _)| p == path) {
        return Ok(c.0);
    }
    if !path.is_file() {
        return Err(EnvError::Mujoco(format!(
            "the model file {} does not exist (the build fetches Gymnasium's; \
             ARA3C_GYMNASIUM_ASSETS names another folder)",
            path.display()
        )));
    }
    let c_path = CString::new(path.to_string_lossy().as_bytes())
        .map_err(|_| EnvError::Mujoco(format!("model path {} holds a NUL", path.display())))?;
    let mut err = vec![0 as c_char; 1000];
    // SAFETY: a NUL-terminated path, no VFS, an error buffer of the size given.
    let m = unsafe { (api.load_xml)(c_path.as_ptr(), std::ptr::null(), err.as_mut_ptr(), 1000) };
    // Compiler notes (a deprecated attribute in Gymnasium's files) are not the user's concern.
    take_warnings();
    if m.is_null() {
        // SAFETY: MuJoCo NUL-terminates the error it wrote into the buffer.
        let msg = unsafe { CStr::from_ptr(err.as_ptr()) }
            .to_string_lossy()
            .trim()
            .to_string();
        return Err(EnvError::Mujoco(format!(
            "cannot load {}: {}",
            path.display(),
            msg.replace('\n', " ")
        )));
    }
    cache.push((path.to_path_buf(), Compiled(m)));
    Ok(m)
}

macro_rules! model_array {
    ($(#[$doc:meta])* $get:ident, $get_mut:ident, $shim:ident, $len:expr) => {
        $(#[$doc])*
        pub fn $get(&self) -> &[f64] {
            let n = $len(self.sizes);
            // SAFETY: the shim returns the model's array of this length, alive as long as self.
            unsafe { std::slice::from_raw_parts(shim::$shim(self.m), n) }
        }
        pub fn $get_mut(&mut self) -> &mut [f64] {
            let n = $len(self.sizes);
            // SAFETY: as above; &mut self makes the borrow unique.
            unsafe { std::slice::from_raw_parts_mut(shim::$shim(self.m), n) }
        }
    };
}

macro_rules! data_array {
    ($(#[$doc:meta])* $get:ident, $get_mut:ident, $shim:ident, $len:expr) => {
        $(#[$doc])*
        pub fn $get(&self) -> &[f64] {
            let n = $len(self.sizes);
            // SAFETY: the shim returns the data's array of this length, alive as long as self.
            unsafe { std::slice::from_raw_parts(shim::$shim(self.d), n) }
        }
        pub fn $get_mut(&mut self) -> &mut [f64] {
            let n = $len(self.sizes);
            // SAFETY: as above; &mut self makes the borrow unique.
            unsafe { std::slice::from_raw_parts_mut(shim::$shim(self.d), n) }
        }
    };
}

/// The accessors, or (built without MuJoCo) stand-ins that are never reached: no [`Sim`] can
/// be made without the library.
#[cfg(ara3c_mujoco)]
mod shim {
    use super::{MjData, MjModel};
    use std::ffi::c_int;
    extern "C" {
        #[link_name = "ara3c_mj_sizes"]
        pub fn sizes(m: *const MjModel, out: *mut c_int);
        #[link_name = "ara3c_mj_timestep"]
        pub fn timestep(m: *const MjModel) -> f64;
        #[link_name = "ara3c_mj_gravity"]
        pub fn gravity(m: *mut MjModel) -> *mut f64;
        #[link_name = "ara3c_mj_qpos0"]
        pub fn qpos0(m: *mut MjModel) -> *mut f64;
        #[link_name = "ara3c_mj_body_mass"]
        pub fn body_mass(m: *mut MjModel) -> *mut f64;
        #[link_name = "ara3c_mj_geom_friction"]
        pub fn geom_friction(m: *mut MjModel) -> *mut f64;
        #[link_name = "ara3c_mj_dof_damping"]
        pub fn dof_damping(m: *mut MjModel) -> *mut f64;
        #[link_name = "ara3c_mj_actuator_gear"]
        pub fn actuator_gear(m: *mut MjModel) -> *mut f64;
        #[link_name = "ara3c_mj_actuator_ctrlrange"]
        pub fn actuator_ctrlrange(m: *mut MjModel) -> *mut f64;
        #[link_name = "ara3c_mj_qpos"]
        pub fn qpos(d: *mut MjData) -> *mut f64;
        #[link_name = "ara3c_mj_qvel"]
        pub fn qvel(d: *mut MjData) -> *mut f64;
        #[link_name = "ara3c_mj_ctrl"]
        pub fn ctrl(d: *mut MjData) -> *mut f64;
        #[link_name = "ara3c_mj_xfrc_applied"]
        pub fn xfrc_applied(d: *mut MjData) -> *mut f64;
        #[link_name = "ara3c_mj_xpos"]
        pub fn xpos(d: *mut MjData) -> *mut f64;
        #[link_name = "ara3c_mj_cfrc_ext"]
        pub fn cfrc_ext(d: *mut MjData) -> *mut f64;
        #[link_name = "ara3c_mj_warning_total"]
        pub fn warning_total(d: *const MjData) -> c_int;
    }
}
#[cfg(not(ara3c_mujoco))]
#[allow(clippy::missing_safety_doc)]
mod shim {
    use super::{MjData, MjModel};
    use std::ffi::c_int;
    macro_rules! never {
        ($($name:ident($t:ty)),*) => {$(
            pub unsafe fn $name(_: *mut $t) -> *mut f64 {
                unreachable!("no Sim is made without MuJoCo")
            }
        )*};
    }
    never!(
        gravity(MjModel),
        qpos0(MjModel),
        body_mass(MjModel),
        geom_friction(MjModel),
        dof_damping(MjModel),
        actuator_gear(MjModel),
        actuator_ctrlrange(MjModel),
        qpos(MjData),
        qvel(MjData),
        ctrl(MjData),
        xfrc_applied(MjData),
        xpos(MjData),
        cfrc_ext(MjData)
    );
    pub unsafe fn sizes(_: *const MjModel, _: *mut c_int) {
        unreachable!("no Sim is made without MuJoCo")
    }
    pub unsafe fn timestep(_: *const MjModel) -> f64 {
        unreachable!("no Sim is made without MuJoCo")
    }
    pub unsafe fn warning_total(_: *const MjData) -> c_int {
        0
    }
}

impl Sim {
    /// A fresh simulation of the model in `path` (parsed once per process).
    pub fn load(path: &Path) -> Result<Sim, EnvError> {
        let api = api()?;
        let base = compiled(api, path)?;
        // SAFETY: copying a valid compiled model into a new one; making its data.
        let m = unsafe { (api.copy_model)(std::ptr::null_mut(), base) };
        if m.is_null() {
            return Err(EnvError::Mujoco(
                "could not copy the model (out of memory?)".into(),
            ));
        }
        let d = unsafe { (api.make_data)(m) };
        if d.is_null() {
            unsafe { (api.delete_model)(m) };
            return Err(EnvError::Mujoco(
                "could not allocate the model's data".into(),
            ));
        }
        let mut s = [0 as c_int; 8];
        // SAFETY: the shim writes 8 ints.
        unsafe { shim::sizes(m, s.as_mut_ptr()) };
        let u = |i: usize| s[i].max(0) as usize;
        Ok(Sim {
            api,
            m,
            d,
            sizes: Sizes {
                nq: u(0),
                nv: u(1),
                nu: u(2),
                na: u(3),
                nbody: u(4),
                ngeom: u(5),
            },
        })
    }

    /// The physics time step (s).
    pub fn timestep(&self) -> f64 {
        // SAFETY: reads one field of a valid model.
        unsafe { shim::timestep(self.m) }
    }

    model_array!(
        /// `opt.gravity` (3).
        gravity, gravity_mut, gravity, |_s: Sizes| 3
    );
    model_array!(
        /// `qpos0`, the reference configuration (`nq`): Gymnasium's `init_qpos`.
        qpos0, qpos0_mut, qpos0, |s: Sizes| s.nq
    );
    model_array!(
        /// `body_mass` (`nbody`).
        body_mass, body_mass_mut, body_mass, |s: Sizes| s.nbody
    );
    model_array!(
        /// `geom_friction` (`ngeom` × 3: sliding, torsional, rolling).
        geom_friction, geom_friction_mut, geom_friction, |s: Sizes| 3 * s.ngeom
    );
    model_array!(
        /// `dof_damping` (`nv`).
        dof_damping, dof_damping_mut, dof_damping, |s: Sizes| s.nv
    );
    model_array!(
        /// `actuator_gear` (`nu` × 6).
        actuator_gear, actuator_gear_mut, actuator_gear, |s: Sizes| 6 * s.nu
    );
    model_array!(
        /// `actuator_ctrlrange` (`nu` × 2).
        ctrlrange, ctrlrange_mut, actuator_ctrlrange, |s: Sizes| 2 * s.nu
    );
    data_array!(
        /// `qpos` (`nq`).
        qpos, qpos_mut, qpos, |s: Sizes| s.nq
    );
    data_array!(
        /// `qvel` (`nv`).
        qvel, qvel_mut, qvel, |s: Sizes| s.nv
    );
    data_array!(
        /// `ctrl` (`nu`).
        ctrl, ctrl_mut, ctrl, |s: Sizes| s.nu
    );
    data_array!(
        /// `xfrc_applied` (`nbody` × 6: force, then torque, in world coordinates).
        xfrc_applied, xfrc_applied_mut, xfrc_applied, |s: Sizes| 6 * s.nbody
    );
    data_array!(
        /// `xpos`, body positions (`nbody` × 3).
        xpos, xpos_mut, xpos, |s: Sizes| 3 * s.nbody
    );
    data_array!(
        /// `cfrc_ext`, external contact forces on each body (`nbody` × 6).
        cfrc_ext, cfrc_ext_mut, cfrc_ext, |s: Sizes| 6 * s.nbody
    );

    /// `mj_resetData`.
    pub fn reset(&mut self) {
        // SAFETY: a valid model/data pair owned by self.
        unsafe { (self.api.reset_data)(self.m, self.d) }
    }

    /// `mj_forward`.
    pub fn forward(&mut self) {
        // SAFETY: as above.
        unsafe { (self.api.forward)(self.m, self.d) }
    }

    /// `mj_step` `n` times, then `mj_rnePostConstraint` (so `cfrc_ext` is current), as
    /// Gymnasium's `MujocoEnv.do_simulation` does.
    pub fn step(&mut self, n: usize) {
        // SAFETY: as above.
        unsafe {
            for _ in 0..n {
                (self.api.step)(self.m, self.d);
            }
            (self.api.rne_post_constraint)(self.m, self.d);
        }
    }

    /// One `mj_step`, nothing else (the physics-only reference rate).
    pub fn step_once(&mut self) {
        // SAFETY: as above.
        unsafe { (self.api.step)(self.m, self.d) }
    }

    /// `mj_setConst`: recomputes what depends on masses (after they changed).
    pub fn set_const(&mut self) {
        // SAFETY: as above.
        unsafe { (self.api.set_const)(self.m, self.d) }
    }

    /// The id of body `name`, if the model has one.
    pub fn body_id(&self, name: &str) -> Option<usize> {
        const MJOBJ_BODY: c_int = 1;
        let c = CString::new(name).ok()?;
        // SAFETY: a valid model and a NUL-terminated name.
        let id = unsafe { (self.api.name2id)(self.m, MJOBJ_BODY, c.as_ptr()) };
        (id >= 0).then_some(id as usize)
    }

    /// The total count of warnings MuJoCo raised on this data (instabilities among them).
    pub fn warning_count(&self) -> i64 {
        // SAFETY: reads the data's warning counters.
        unsafe { shim::warning_total(self.d) as i64 }
    }
}
