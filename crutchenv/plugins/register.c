// Registers the crutchgait plugins with MuJoCo when the library is loaded
// (mujoco.mj_loadPluginLibrary).
#include <mujoco/mujoco.h>

void crutchgait_register_muscle(void);
void crutchgait_register_shoulder(void);
void crutchgait_register_contact(void);
void crutchgait_register_joint_passive(void);
void crutchgait_register_bdf2(void);

mjPLUGIN_LIB_INIT(crutchgait) {
  crutchgait_register_muscle();
  crutchgait_register_shoulder();
  crutchgait_register_contact();
  crutchgait_register_joint_passive();
  crutchgait_register_bdf2();
}
