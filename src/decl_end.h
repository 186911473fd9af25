
/* Names of 0.2.0 pre-releases, before the lifecycle rule of the top comment
   (init: no allocation; create/destroy: owns heap memory). They expand to
   the new names and go away in 0.3.0. */
#define ppd_line_work_init    ppd_line_work_create
#define ppd_line_work_free    ppd_line_work_destroy
#define ppd_sim_work_init     ppd_sim_work_create
#define ppd_sim_work_free     ppd_sim_work_destroy
#define ppd_obs_init          ppd_obs_create
#define ppd_obs_free          ppd_obs_destroy
#define ppd_obs_work_init     ppd_obs_work_create
#define ppd_obs_work_free     ppd_obs_work_destroy
#define ppd_sbc_init          ppd_sbc_create
#define ppd_sbc_free          ppd_sbc_destroy
#define ppd_flow_trainer_init ppd_flow_trainer_create

#ifdef __cplusplus
}
#endif
#endif /* PPDSBI_H */
